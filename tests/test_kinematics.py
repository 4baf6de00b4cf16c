"""UR5e MJCF and kinematics: MJCF == constants, FK == MuJoCo, IK reaches the workspace, tool
points down with the documented yaw, servos track a Cartesian line, MJX accepts the model."""
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hclm_jax import workspace
from hclm_jax.env import kinematics as K

MJCF = Path(__file__).resolve().parents[1] / "mjcf" / "ur5e.xml"
LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
         "wrist_3_link")

_fk = jax.jit(jax.vmap(K.forward))
_ik = jax.jit(jax.vmap(K.ik_down, in_axes=(0, 0, None)))
_ik1 = jax.jit(K.ik_down)
_fk1 = jax.jit(K.forward)


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(MJCF))


def _quat_rx(a):
    return np.array([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])


def _same_quat(q1, q2):
    return min(np.abs(q1 - q2).max(), np.abs(q1 + q2).max()) < 1e-9


@jax.jit
def _ik_path(points, yaws, q0):
    """IK along a path (points [T, 3], yaws [T]), each step's q_ref the previous answer.

    Returns q [T, 6] and err [T]."""
    def step(q_prev, x):
        sol = K.ik_down(x[0], x[1], q_prev)
        return sol.q, sol
    _, sols = jax.lax.scan(step, jnp.asarray(q0, jnp.float32), (points, yaws))
    return sols.q, sols.err


def test_mjcf_matches_constants(model):
    m = model
    assert tuple(m.joint(i).name for i in range(m.njnt)) == K.JOINT_NAMES
    assert tuple(m.actuator(i).name for i in range(m.nu)) == K.JOINT_NAMES
    assert m.body("base").parentid[0] == 0
    np.testing.assert_allclose(m.body("base").pos, 0.0)
    np.testing.assert_allclose(m.body("base").quat, [1, 0, 0, 0])
    assert _same_quat(m.body(LINKS[0]).quat, [np.cos(K.BASE_YAW / 2), 0, 0, np.sin(K.BASE_YAW / 2)])
    for i in range(5):  # DH link i sits in link i-1 at (a_i, 0, d_i), turned by Rx(alpha_i)
        child = m.body(LINKS[i + 1])
        assert child.parentid[0] == m.body(LINKS[i]).id
        np.testing.assert_allclose(child.pos, [K.DH_A[i], 0.0, K.DH_D[i]], atol=1e-12)
        assert _same_quat(child.quat, _quat_rx(K.DH_ALPHA[i]))
    np.testing.assert_allclose(m.body(K.CUP_BODY).pos, [0, 0, K.DH_D[5]], atol=1e-12)
    np.testing.assert_allclose(m.site(K.TIP_SITE).pos, [0, 0, K.TOOL_LENGTH], atol=1e-12)
    np.testing.assert_allclose(m.jnt_axis, np.tile([0.0, 0.0, 1.0], (6, 1)))
    key = m.key("home")
    np.testing.assert_allclose(key.qpos, K.HOME_Q, atol=1e-9)
    np.testing.assert_allclose(key.ctrl, K.HOME_Q, atol=1e-9)
    kp, kv = m.actuator_gainprm[:, 0], -m.actuator_biasprm[:, 2]
    np.testing.assert_allclose(-m.actuator_biasprm[:, 1], kp)
    np.testing.assert_allclose(kv / kp, K.SERVO_LEAD)
    # Stability of the servos under implicitfast needs timestep <= 2 kv / kp (measured).
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.timestep <= 2 * K.SERVO_LEAD
    np.testing.assert_allclose(m.body_gravcomp[m.body(LINKS[0]).id:], 1.0)
    # Never rendered; only the cup (a box: MJX has no cylinder-box collider) collides.
    assert (m.geom_group == 3).all()
    colliding = [m.geom(i).name for i in range(m.ngeom)
                 if m.geom_contype[i] or m.geom_conaffinity[i]]
    assert colliding == [K.CUP_GEOM]
    assert m.geom(K.CUP_GEOM).type[0] == mujoco.mjtGeom.mjGEOM_BOX
    cup = m.geom(K.CUP_GEOM)
    np.testing.assert_allclose(cup.pos[2] + cup.size[2], K.TOOL_LENGTH)  # tip = bottom face


def test_forward_matches_mujoco(model):
    m, d = model, mujoco.MjData(model)
    qs = np.random.default_rng(0).uniform(-2 * np.pi, 2 * np.pi, (64, 6))
    pos, rot = _fk(qs)
    sid = m.site(K.TIP_SITE).id
    for q, p, r in zip(qs, np.asarray(pos), np.asarray(rot)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(p, d.site_xpos[sid], atol=1e-5)
        np.testing.assert_allclose(r, d.site_xmat[sid].reshape(3, 3), atol=1e-5)


def test_home_pose_points_down_outside_the_workspace():
    pos, rot = _fk1(K.HOME_Q)
    np.testing.assert_allclose(pos, K.HOME_TIP, atol=1e-5)
    np.testing.assert_allclose(rot, K.down_rotation(K.HOME_YAW), atol=1e-5)
    assert K.HOME_TIP[0] + 0.0075 * np.sqrt(2) < workspace.X_BOUNDS[0]  # cup clear of the view
    assert int(K.configuration(K.HOME_Q)) == 6
    sol = _ik1(K.HOME_TIP, K.HOME_YAW, K.HOME_Q)
    np.testing.assert_allclose(sol.q, K.HOME_Q, atol=1e-4)


def test_ik_reaches_random_workspace_targets():
    rng = np.random.default_rng(1)
    n = 1000
    pos = np.stack([rng.uniform(*workspace.X_BOUNDS, n), rng.uniform(*workspace.Y_BOUNDS, n),
                    rng.uniform(0.0, 0.3, n)], -1).astype(np.float32)
    yaw = rng.uniform(-np.pi, np.pi, n).astype(np.float32)
    sol = _ik(pos, yaw, K.HOME_Q)
    q, err = np.asarray(sol.q), np.asarray(sol.err)
    assert np.isfinite(q).all() and np.isfinite(err).all()
    tip, rot = (np.asarray(a) for a in _fk(q))
    np.testing.assert_allclose(err, np.linalg.norm(tip - pos, axis=-1), atol=1e-6)
    # Everything within 0.85 m of the base axis is reachable for z in [0, 0.3] (measured reach
    # 0.926 m at z = 0, 0.856 m at z = 0.3, i.e. all but the far corners).
    inner = np.hypot(pos[:, 0], pos[:, 1]) <= 0.85
    reached = err < 1e-3
    assert inner.sum() >= 200 and reached[inner].all()
    assert err[reached].max() < 1e-5
    print(f"\nIK: {reached.mean():.4f} of {n} random workspace targets (z in [0, 0.3]) reached; "
          f"max err {err[reached].max() * 1e3:.4f} mm")
    # Straight down (angle between tool axis and -z, computed from the sine for float32) ...
    tilt = np.degrees(np.arcsin(np.clip(np.hypot(rot[:, 0, 2], rot[:, 1, 2]), 0, 1)))
    assert tilt[reached].max() < 0.1 and (rot[reached, 2, 2] < 0).all()
    # ... with the asked yaw: the cup's x axis is (cos yaw, sin yaw, 0).
    dyaw = np.asarray(workspace.wrap_angle(jax.vmap(K.tool_yaw)(rot) - yaw))
    assert np.abs(dyaw[reached]).max() < 1e-4
    np.testing.assert_allclose(rot[reached], np.asarray(jax.vmap(K.down_rotation)(yaw))[reached],
                               atol=1e-5)
    # The home configuration is kept, and joints stay within pi of home.
    assert (np.asarray(jax.vmap(K.configuration)(q[reached])) == 6).all()
    assert (np.abs(q - K.HOME_Q) <= np.pi + 1e-5).all()


@pytest.mark.parametrize("z, expected", [(0.02, 1.0), (0.3, 0.989)])
def test_reachable_fraction_of_workspace(z, expected):
    xs, ys = np.meshgrid(np.linspace(*workspace.X_BOUNDS, 51),
                         np.linspace(*workspace.Y_BOUNDS, 101))
    pos = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], -1).astype(np.float32)
    err = np.asarray(_ik(pos, np.zeros(len(pos), np.float32), K.HOME_Q).err)
    reached = err < 1e-3
    print(f"\nreachable fraction of the workspace at z = {z}: {reached.mean():.4f}")
    assert abs(reached.mean() - expected) < 0.005
    if not reached.all():
        r = np.hypot(pos[:, 0], pos[:, 1])
        r_max = r[reached].max()
        assert r[~reached].min() >= r_max - 1e-3  # only the far corners fail
        # Outside, the clipped closed form stretches the arm towards the target: its error is
        # about the distance beyond reach (never more), e.g. 43 mm at the corner (0.75, 0.5, 0.3).
        excess = r[~reached] - r_max
        assert (err[~reached] <= excess + 2e-3).all() and (err[~reached] >= 0.8 * excess).all()


def test_all_eight_configurations_reach_a_central_target():
    pos, yaw = np.array([0.5, 0.1, 0.1], np.float32), np.float32(0.7)
    configs = jnp.arange(8)
    sol = jax.jit(jax.vmap(K.ik_down, in_axes=(None, None, None, 0)))(pos, yaw, K.HOME_Q, configs)
    assert np.asarray(sol.err).max() < 1e-5
    q = np.asarray(sol.q)
    assert len({tuple(np.round(x, 3)) for x in q}) == 8
    np.testing.assert_array_equal(np.asarray(jax.vmap(K.configuration)(q)), np.arange(8))


def test_unreachable_and_degenerate_targets_are_finite():
    pos = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 0.0, -1.0],
                    [0.05, 0.05, 0.1], [0.0, 0.0, 2.0]], np.float32)
    sol = _ik(pos, np.zeros(len(pos), np.float32), K.HOME_Q)
    assert np.isfinite(np.asarray(sol.q)).all() and np.isfinite(np.asarray(sol.err)).all()
    assert (np.asarray(sol.err) > 0.05).all()


def test_yaw_turns_only_wrist_3_and_unwraps_near_reference():
    p = np.array([0.5, -0.2, 0.1], np.float32)
    q0 = _ik1(p, 0.0, K.HOME_Q).q
    # yaw = pi/2: the cup's x axis is world +y, its y axis world +x (tool axis down).
    _, rot = _fk1(_ik1(p, np.pi / 2, q0).q)
    np.testing.assert_allclose(rot, [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-5)
    for dy in (0.3, -1.0, 2.5):
        q = _ik1(p, dy, q0).q
        np.testing.assert_allclose(q[:5], q0[:5], atol=1e-5)
        np.testing.assert_allclose(q[5] - q0[5], -dy, atol=1e-5)  # tool down: q6 turns as -yaw
    # Yaw 3.0 and -3.28 are the same pose: wrist_3 takes the copy nearest q_ref either way.
    qa = _ik1(p, 3.0, q0).q
    qb = _ik1(p, 3.0 - 2 * np.pi, q0).q
    np.testing.assert_allclose(qa, qb, atol=1e-5)
    assert abs(qa[5] - q0[5]) <= np.pi
    q_far = _ik1(p, 0.0, q0.at[5].add(4 * np.pi)).q
    np.testing.assert_allclose(q_far[5], q0[5] + 4 * np.pi, atol=1e-4)


def test_continuous_path_gives_continuous_joints():
    t = np.linspace(0.0, 1.0, 400, dtype=np.float32)
    a, b = np.array([0.3, 0.45, 0.25]), np.array([0.7, -0.45, 0.01])
    pts = (a + t[:, None] * (b - a)).astype(np.float32)
    yaws = (2.0 + 3.0 * t).astype(np.float32)  # crosses pi, where the yaw angle wraps
    q0 = _ik1(pts[0], yaws[0], K.HOME_Q).q
    q, err = (np.asarray(x) for x in _ik_path(pts, yaws, q0))
    assert np.asarray(err).max() < 1e-5
    dq = np.abs(np.diff(np.vstack([np.asarray(q0), q]), axis=0))
    assert dq.max() < 0.05  # 2.5 mm and 7.5 mrad of yaw per step: no branch flips or wraps


def _track(m, ff, start, end, speed=0.5, hold=0.3):
    """Servo along a straight line in MuJoCo C, IK every control step (= physics step).

    Returns (tip error at rest before the move, lag [n] while moving, error after ``hold`` s).
    """
    d = mujoco.MjData(m)
    dt = m.opt.timestep
    n = int(round(np.linalg.norm(end - start) / speed / dt))
    s = np.minimum(np.arange(1, n + 1 + int(round(hold / dt))) / n, 1.0)
    pts = (start + s[:, None] * (end - start)).astype(np.float32)
    q0 = _ik1(start, 0.0, K.HOME_Q).q
    q, err = (np.asarray(x) for x in _ik_path(pts, np.zeros(len(s), np.float32), q0))
    assert err.max() < 1e-5
    d.qpos[:] = d.ctrl[:] = np.asarray(q0)
    sid = m.site(K.TIP_SITE).id
    for _ in range(60):
        mujoco.mj_step(m, d)
    rest = np.linalg.norm(d.site_xpos[sid] - start)
    if ff:
        q = np.asarray(K.servo_ctrl(q, np.diff(np.vstack([np.asarray(q0), q]), axis=0) / dt))
    tip_err = []
    for k in range(len(s)):
        d.ctrl[:] = q[k]
        mujoco.mj_step(m, d)
        tip_err.append(np.linalg.norm(d.site_xpos[sid] - pts[k]))
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    return rest, np.array(tip_err[:n]), tip_err[-1]


@pytest.mark.parametrize("ff", [False, True])
def test_servos_track_a_cartesian_line(model, ff):
    m = model
    assert m.opt.timestep == 0.005 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    lines = [((0.4, -0.1, 0.15), (0.6, -0.1, 0.15)), ((0.5, 0.3, 0.25), (0.5, 0.3, 0.05)),
             ((0.3, -0.4, 0.1), (0.45, -0.27, 0.1))]
    for start, end in lines:
        rest, lag, final = _track(m, ff, np.array(start), np.array(end))
        print(f"\nfeed-forward {ff}: {start}->{end} lag mean {lag.mean() * 1e3:.2f} mm, "
              f"max {lag.max() * 1e3:.2f} mm; 0.3 s after the end {final * 1e3:.4f} mm")
        assert rest < 1e-5  # gravcomp: no sag at rest
        assert final < 1e-3
        # Steady lag = SERVO_LEAD * speed = 2.5 mm; the feed-forward cancels it.
        assert lag.mean() < (0.3e-3 if ff else 3.0e-3)
        assert lag.max() < 10e-3


def test_mjx_accepts_the_model(model):
    from mujoco import mjx

    m = model
    mx = mjx.put_model(m, impl="jax")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    d.ctrl[:] = K.HOME_Q + np.array([0.05, -0.05, 0.05, 0.1, -0.1, 0.2])
    mujoco.mj_forward(m, d)
    dx = mjx.put_data(m, d, impl="jax")
    step = jax.jit(mjx.step)
    for _ in range(3):
        dx = step(mx, dx)
        mujoco.mj_step(m, d)
        np.testing.assert_allclose(np.asarray(dx.qpos), d.qpos, atol=1e-4)
    # MJX applies the bodies' gravcomp like MuJoCo C does.
    assert np.abs(d.qfrc_gravcomp).max() > 1.0
    np.testing.assert_allclose(np.asarray(dx.qfrc_gravcomp), d.qfrc_gravcomp, rtol=1e-3, atol=1e-3)
