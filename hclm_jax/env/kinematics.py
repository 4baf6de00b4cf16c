"""UR5e + suction tool kinematics in JAX: forward kinematics and top-down analytic IK.

The arm is ``mjcf/ur5e.xml`` (DESIGN section 3); this module holds the same numbers and
``tests/test_kinematics.py`` asserts that the two agree (body offsets, site offset, keyframe,
FK against MuJoCo). Nothing is read from disk here.

Frames and conventions:
- World: z up, metres, robot base at the origin, table top at z = 0 (DESIGN section 2).
- DH: standard Denavit-Hartenberg, ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, with the
  published UR5e parameters. The DH base frame is the world frame turned by pi about z
  (``BASE_YAW``), so ``shoulder_pan = 0`` points the arm at world +x (the workspace).
- Tool: the suction tip is ``TOOL_LENGTH`` along the flange's z axis, with the flange's
  orientation. Tip frame: z = tool axis (out of the flange), x and y = the cup's footprint axes.
- Top-down poses (``ik_down``): the tool axis is world -z, and the cup's x axis is
  ``(cos yaw, sin yaw, 0)``. So yaw = 0 aligns the cup's x with world x, and a larger yaw turns
  the cup counter-clockwise seen from above (the right-hand rotation about world +z). Since
  tip z points down, the cup's y axis is ``(sin yaw, -cos yaw, 0)``; the rotation matrix is
  ``down_rotation(yaw)``. An object held by the cup turns with it: raising yaw by d turns the
  object by +d about world z. At a fixed tip position only wrist_3 changes with yaw, and it
  turns the other way: q6 = const - yaw (the tool axis points down, along -z).

All functions take one pose or one joint vector; batch them with ``jax.vmap``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
TIP_SITE = "suction_tip"
CUP_GEOM = "suction_cup"
CUP_BODY = "suction"

# Standard DH parameters of the UR5e (published), metres and radians. [6] each.
DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])
# Yaw of the DH base frame in the world (the shoulder body's quat in the MJCF).
BASE_YAW = math.pi
# Flange origin to the centre of the cup's bottom face, along the flange z axis (m).
TOOL_LENGTH = 0.1

# Home: tool straight down, yaw 0, tip at HOME_TIP, shoulder/elbow/wrist configuration
# "elbow up, wrist down" (the branch ik_down keeps when q_ref = HOME_Q). HOME_Q is the
# analytic IK of that pose; the MJCF keyframe "home" holds the same numbers.
HOME_TIP = np.array([0.2, 0.0, 0.35])
HOME_YAW = 0.0
HOME_Q = np.array(
    [-0.7295040719, -2.4443269847, 2.1488761914, -1.2753455334, -1.5707963268, -2.3003003986]
)

# Position servos: kv / kp (s) of every actuator in the MJCF. A joint target moving at speed v
# lags by SERVO_LEAD * v at steady state; servo_ctrl adds that lead. With implicitfast the servos
# were stable for timestep <= 2 * SERVO_LEAD (0.01 s) and unstable beyond (measured).
SERVO_LEAD = 0.005


class IKSolution(NamedTuple):
    """Result of ``ik_down``: joint angles ``q`` [6] (rad) and tip position error ``err`` [] (m)."""

    q: jax.Array
    err: jax.Array


def _rot_z(t):
    c, s = jnp.cos(t), jnp.sin(t)
    z, o = jnp.zeros_like(t), jnp.ones_like(t)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def _dh(q, d, a, alpha):
    """Homogeneous transform [4, 4] of one DH link: Rz(q) Tz(d) Tx(a) Rx(alpha)."""
    cq, sq = jnp.cos(q), jnp.sin(q)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return jnp.array(
        [
            [cq, -sq * ca, sq * sa, a * cq],
            [sq, cq * ca, -cq * sa, a * sq],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _chain(q):
    """DH-base-frame transforms [4, 4] of frames 1..6: tuple of six, T_0i."""
    t = jnp.eye(4, dtype=q.dtype)
    out = []
    for i in range(6):
        t = t @ _dh(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
        out.append(t)
    return out


def forward(q):
    """Suction tip pose in the world frame.

    Args:
      q: joint angles [6] (rad), order ``JOINT_NAMES``.
    Returns:
      (pos [3], rot [3, 3]): tip position (m) and tip frame axes as columns (world from tip),
      equal to MuJoCo's ``site_xpos`` / ``site_xmat`` of ``suction_tip``.
    """
    q = jnp.asarray(q, jnp.result_type(float))
    t06 = _chain(q)[-1]
    base = _rot_z(jnp.asarray(BASE_YAW, q.dtype))
    rot = base @ t06[:3, :3]
    pos = base @ (t06[:3, 3] + TOOL_LENGTH * t06[:3, 2])
    return pos, rot


def down_rotation(yaw):
    """Tip rotation [3, 3] (world from tip) of a tool pointing straight down with ``yaw`` (rad).

    Columns: cup x = (cos, sin, 0), cup y = (sin, -cos, 0), tool axis = (0, 0, -1).
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.array([[c, s, z], [s, -c, z], [z, z, -o]])


def tool_yaw(rot):
    """Yaw (rad, in [-pi, pi]) of a tip rotation [3, 3]: the heading of the cup's x axis seen
    from above. Inverse of ``down_rotation`` for downward poses."""
    return jnp.arctan2(rot[1, 0], rot[0, 0])


def _wrap(t):
    return jnp.mod(t + math.pi, 2.0 * math.pi) - math.pi


def _rigid_inv(t):
    """Inverse [4, 4] of a rigid transform [4, 4]."""
    rt = t[:3, :3].T
    return jnp.eye(4, dtype=t.dtype).at[:3, :3].set(rt).at[:3, 3].set(-rt @ t[:3, 3])


def _ik_branch(p06, r06, config, q6_fallback):
    """One closed-form solution [6] for a flange pose (p06 [3], r06 [3, 3], DH base frame).

    ``config`` (int32 [], 0..7) picks the branch; bits (4, 2, 1) as in ``configuration``.
    Arguments of asin/acos are clipped, so an unreachable pose still gives finite angles;
    callers check the error by forward kinematics. ``q6_fallback`` is used for wrist_3 at the
    wrist singularity (sin q5 = 0), which top-down poses never reach.
    """
    d1, d4, d5, d6 = DH_D[0], DH_D[3], DH_D[4], DH_D[5]
    a2, a3 = DH_A[1], DH_A[2]
    shoulder, wrist, elbow = (config // 4) % 2 == 1, (config // 2) % 2 == 1, config % 2 == 1
    # Joint 2's axis z1 = (sin q1, -cos q1, 0); the wrist centre p05 lies d4 along it:
    # p05 . z1 = d4.
    p05 = p06 - d6 * r06[:, 2]
    r = jnp.maximum(jnp.hypot(p05[0], p05[1]), 1e-9)
    phi = jnp.arctan2(p05[1], p05[0])
    off = jnp.arcsin(jnp.clip(d4 / r, -1.0, 1.0))
    q1 = jnp.where(shoulder, phi + math.pi - off, phi + off)
    z1 = jnp.stack([jnp.sin(q1), -jnp.cos(q1), jnp.zeros_like(q1)])
    # p06 . z1 = d4 + d6 cos q5.
    c5 = jnp.clip((p06 @ z1 - d4) / d6, -1.0, 1.0)
    q5 = jnp.where(wrist, -1.0, 1.0) * jnp.arccos(c5)
    s5 = jnp.sin(q5)
    # z1 seen from the flange frame is (cos q6 sin q5, -sin q6 sin q5, cos q5).
    v = r06.T @ z1
    sgn = jnp.where(s5 >= 0.0, 1.0, -1.0)
    q6 = jnp.where(jnp.abs(s5) > 1e-6, jnp.arctan2(-v[1] * sgn, v[0] * sgn), q6_fallback)
    # The planar 3R chain (joints 2-4, parallel axes z1): frame 4 in frame 1.
    t06 = jnp.eye(4, dtype=p06.dtype).at[:3, :3].set(r06).at[:3, 3].set(p06)
    t46 = _dh(q5, d5, 0.0, DH_ALPHA[4]) @ _dh(q6, d6, 0.0, DH_ALPHA[5])
    t14 = _rigid_inv(_dh(q1, d1, 0.0, DH_ALPHA[0])) @ t06 @ _rigid_inv(t46)
    px, py = t14[0, 3], t14[1, 3]
    c3 = jnp.clip((px * px + py * py - a2 * a2 - a3 * a3) / (2.0 * a2 * a3), -1.0, 1.0)
    q3 = jnp.where(elbow, -1.0, 1.0) * jnp.arccos(c3)
    q2 = jnp.arctan2(py, px) - jnp.arctan2(a3 * jnp.sin(q3), a2 + a3 * jnp.cos(q3))
    # Frame 4's x axis in frame 1 is at angle q2 + q3 + q4.
    q4 = jnp.arctan2(t14[1, 0], t14[0, 0]) - q2 - q3
    return jnp.stack([q1, q2, q3, q4, q5, q6])


def configuration(q):
    """Configuration (IK branch) [] int32 in 0..7 of joint angles ``q`` [6].

    Bits (4, 2, 1): shoulder (q1 is the second of the two theta1 solutions for its wrist
    centre), wrist (sin q5 < 0), elbow (sin q3 < 0). HOME_Q is 6: second shoulder solution,
    q5 = -pi/2 (wrist down), q3 > 0 (elbow up).
    """
    q = jnp.asarray(q, jnp.result_type(float))
    t = _chain(q)
    p05 = t[4][:3, 3]
    phi = jnp.arctan2(p05[1], p05[0])
    r = jnp.maximum(jnp.hypot(p05[0], p05[1]), 1e-9)
    off = jnp.arcsin(jnp.clip(DH_D[3] / r, -1.0, 1.0))
    shoulder = jnp.abs(_wrap(q[0] - phi - math.pi + off)) < jnp.abs(_wrap(q[0] - phi - off))
    wrist = jnp.sin(q[4]) < 0.0
    elbow = jnp.sin(q[2]) < 0.0
    return 4 * shoulder.astype(jnp.int32) + 2 * wrist.astype(jnp.int32) + elbow.astype(jnp.int32)


def ik_down(pos, yaw, q_ref, config=None):
    """Joint angles that put the suction tip at ``pos``, tool straight down, turned by ``yaw``.

    Analytic UR inverse kinematics. Of its 8 solutions, the one with the shoulder, elbow and
    wrist configuration of ``q_ref`` (``configuration``) is returned, each joint unwrapped to
    the 2 pi copy nearest ``q_ref``. With ``q_ref`` = the previous target, a continuous
    Cartesian path gives a continuous joint path and wrist_3 turns the short way (|dq6| <= pi).
    With ``q_ref = HOME_Q`` every workspace target gets the home configuration (elbow up,
    wrist down). The configuration is kept even where another one would reach and this one
    cannot (the arm never flips on its own).

    Args:
      pos: tip target [3] (m, world frame).
      yaw: [] cup heading (rad); see the module docstring for the convention.
      q_ref: [6] reference joint angles (rad), e.g. the current or previous target.
      config: optional [] int32 configuration to use instead of ``configuration(q_ref)``.
    Returns:
      IKSolution(q [6], err []): ``err`` is the tip position error (m) of ``q`` by forward
      kinematics: ~1e-6 (float32) where reachable, large where not; never NaN. Where
      unreachable, ``q`` is the clipped closed-form answer, the arm stretched towards the
      target; beyond the reach ``err`` is about the distance beyond it.
    """
    pos = jnp.asarray(pos, jnp.result_type(float))
    q_ref = jnp.asarray(q_ref, pos.dtype)
    rot = down_rotation(jnp.asarray(yaw, pos.dtype))
    flange = pos - TOOL_LENGTH * rot[:, 2]
    base_t = _rot_z(jnp.asarray(-BASE_YAW, pos.dtype))
    if config is None:
        config = configuration(q_ref)
    q = _ik_branch(base_t @ flange, base_t @ rot, jnp.asarray(config, jnp.int32), q_ref[5])
    q = q_ref + _wrap(q - q_ref)
    err = jnp.linalg.norm(forward(q)[0] - pos)
    return IKSolution(q=q, err=err)


def servo_ctrl(q_target, q_target_vel):
    """Position-servo command [6] that tracks a moving joint target without steady lag.

    The MJCF servos apply ``kp (ctrl - q) - kv qdot``; with ``ctrl = q* + (kv/kp) qdot*`` the
    force vanishes when ``q = q*`` and ``qdot = qdot*``.

    Args:
      q_target: [6] desired joint angles (rad).
      q_target_vel: [6] their rate of change (rad/s), e.g. a finite difference of IK targets.
    """
    return q_target + SERVO_LEAD * q_target_vel
