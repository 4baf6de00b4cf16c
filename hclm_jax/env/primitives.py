"""Push and pick&place primitives as fixed-length, jit-compiled control schedules (DESIGN section 5).

Both primitives run through ONE ``lax.scan`` over control steps (so one MJX step is traced and
compiled for both): a primitive is a table of segments, each a straight move of the suction tip
from wherever the previous segment left it to an end pose (x, y, z, yaw), over a fixed number of
control steps. Descent segments stop early ("latch") on contact and hold the tip where it touched:
the heightmap height only says where the descent starts, never where it ends.

pick&place (segments):
  0 transit above the pick point   1 descend until the cup touches (suction on if graspable)
  2 lift to the travel height      3 transit above the place point, turning by the place angle
  4 descend until the held object touches something   5 release and lift
push:
  0 transit above the start        1 descend until contact or the push height
  2 move ``push_length`` horizontally along the push angle   3 lift   (4, 5 empty)
Then the scene settles: up to ``settle_steps`` control steps, stopping early once every free
object is slower than ``settle_speed`` (a ``while_loop``: under ``vmap`` it runs until all envs
have settled, the settled ones masked).

Kinematic moves (``PrimitiveConfig.kinematic_moves``, default on; issue 12 item 4): the
segments in which nothing the cup does can change the outcome (both transits above the scene,
the lift after the release, the push's lift) do not servo the arm there over ``transit_time``
/ ``lift_time``: the arm's joints are set to the IK solution of the segment's end (a held
object moves with the cup, rigidly, at its weld pose) and the scene then steps for
``kinematic_steps`` control steps. Pick&place then scans 3 k + 55 control steps instead of
130, a push 2 k + 55 (k = ``kinematic_steps``; the default times), so the two primitives'
schedules are nearly equal and a batch of either costs the same.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hclm_jax import config_checks as check
from hclm_jax import workspace as ws
from hclm_jax.env import kinematics, layout, physics, suction
from hclm_jax.env.scene import Scene

PUSH, PICK_PLACE = 0, 1
N_SEGMENTS = 6
_DESCEND_CUP, _DESCEND_HELD = 1, 2


@dataclasses.dataclass(frozen=True)
class PrimitiveConfig:
    """Timing and geometry of the primitives (our choices: Ravens moves by fixed step sizes).

    Attributes:
      control_substeps: physics steps per control update (IK and new joint targets; >= 1).
      transit_time: seconds of each transit above a point (segments 0 and 3; > 0).
      descent_time: seconds of each descent (segments 1 and 4; early stop on contact; > 0).
      lift_time: seconds of each lift (segments 2 and 5; > 0).
      push_time: seconds of the horizontal push (0.15 m in 0.35 s = 0.43 m/s; > 0).
      approach_height: the descent starts this far (m, >= 0) above the heightmap height at the
        point.
      descent_depth: it may go this far (m, >= 0) below the heightmap height before giving up.
      travel_clearance: transit height = highest point of the scene + held object + this (m, >= 0).
      push_length: length (m) of the push (paper: 15 cm; > 0).
      push_height: height (m, >= 0) of the cup bottom above the table while pushing on the table.
      settle_steps: cap on control steps of settling after a primitive (>= 0).
      settle_speed: objects slower than this (m/s, > 0) count as settled (DESIGN section 5: 5e-3).
      lowered_threshold: a push succeeded if some object's top came down by more than this
        (m, >= 0).
      kinematic_moves: set the arm at the end of every segment whose outcome is already decided
        (both transits, the lift after the release, the push's lift) instead of servoing it
        there (module docstring). Our choice (the paper and Ravens move the arm physically;
        transits are above the scene and only the cup collides, so only the simulated time
        differs): on, 2.2x fewer control steps per primitive; off, every move is servoed
        (smooth movies, the schedule of sessions 1-30).
      kinematic_steps: control steps (>= 1) the scene steps after a kinematic move.
    """

    control_substeps: int = 2
    transit_time: float = 0.3
    descent_time: float = 0.2
    lift_time: float = 0.15
    push_time: float = 0.35
    approach_height: float = 0.05
    descent_depth: float = 0.03
    travel_clearance: float = 0.04
    push_length: float = 0.15
    push_height: float = 0.01
    settle_steps: int = 40
    settle_speed: float = 5e-3
    lowered_threshold: float = 0.01
    kinematic_moves: bool = True
    kinematic_steps: int = 1

    def __post_init__(self):
        check.at_least(self, "control_substeps", 1)
        for name in ("transit_time", "descent_time", "lift_time", "push_time"):
            check.above(self, name, 0, unit="s")
        for name in ("approach_height", "descent_depth", "travel_clearance", "push_height",
                     "lowered_threshold"):
            check.at_least(self, name, 0, unit="m")
        check.above(self, "push_length", 0, unit="m")
        check.at_least(self, "settle_steps", 0)
        check.above(self, "settle_speed", 0, unit="m/s")
        check.boolean(self, "kinematic_moves")
        check.positive_int(self, "kinematic_steps")

    def control_dt(self, timestep: float) -> float:
        return self.control_substeps * timestep

    def segment_steps(self, timestep: float) -> np.ndarray:
        """[2, N_SEGMENTS] control steps of each segment, row PUSH and row PICK_PLACE."""
        dt = self.control_dt(timestep)
        n = lambda s: max(1, int(round(s / dt)))
        kin = self.kinematic_segments()
        steps = np.array([
            [n(self.transit_time), n(self.descent_time), n(self.push_time), n(self.lift_time), 0, 0],
            [n(self.transit_time), n(self.descent_time), n(self.lift_time),
             n(self.transit_time), n(self.descent_time), n(self.lift_time)],
        ], np.int32)
        return np.where(kin & (steps > 0), self.kinematic_steps, steps).astype(np.int32)

    def kinematic_segments(self) -> np.ndarray:
        """[2, N_SEGMENTS] bool: the segments run as kinematic moves, rows PUSH and PICK_PLACE."""
        kin = np.array([[1, 0, 0, 1, 0, 0], [1, 0, 0, 1, 0, 1]], bool)
        return kin & self.kinematic_moves


@struct.dataclass
class ArmState:
    """The commanded arm: joint targets [6] and the tip pose they were solved for [4] (x,y,z,yaw)."""

    q_cmd: jax.Array
    pose_cmd: jax.Array


@struct.dataclass
class PrimitiveResult:
    """Outcome flags of one primitive (all scalars)."""

    picked: jax.Array  # bool: an object was held after the lift (pick&place)
    placed: jax.Array  # bool: a held object was released at the place point
    held_object: jax.Array  # int32: object index that was picked, -1 if none
    lift_height: jax.Array  # float: held object's lowest point at the end of the lift (m), 0 if none
    lowered: jax.Array  # bool: some object's top came down by > lowered_threshold (push)
    ik_error: jax.Array  # float: worst tip position error of the IK along the path (m)
    physics_steps: jax.Array  # int32: physics steps taken, settling included


@struct.dataclass
class _Carry:
    pstate: physics.PhysicsState
    arm: ArmState
    seg: jax.Array
    seg_start: jax.Array  # [4]
    latched: jax.Array
    hang: jax.Array  # held object's lowest point below the tip (m)
    picked: jax.Array
    lift_height: jax.Array
    placed: jax.Array
    held: jax.Array
    ik_error: jax.Array


def tip_pose(scene: Scene, pstate: physics.PhysicsState) -> jax.Array:
    """Measured suction tip pose [4] (x, y, z, yaw)."""
    d = pstate.data
    pos = d.site_xpos[scene.ids.tip_site]
    yaw = kinematics.tool_yaw(d.site_xmat[scene.ids.tip_site])
    return jnp.concatenate([pos, yaw[None]])


def object_top_heights(scene: Scene, pstate: physics.PhysicsState, model=None) -> jax.Array:
    """Highest point (m) of each object: [N]. Uses each box's rotated half extents."""
    return _object_extreme(scene, pstate, model, top=True)


def object_bottom_heights(scene: Scene, pstate: physics.PhysicsState, model=None) -> jax.Array:
    """Lowest point (m) of each object: [N]."""
    return _object_extreme(scene, pstate, model, top=False)


def _object_extreme(scene, pstate, model, top: bool):
    ids = scene.ids
    model = scene.model if model is None else model
    d = pstate.data
    g = np.nonzero(ids.geom_object >= 0)[0]
    size = model.geom_size[g]
    reach = jnp.sum(jnp.abs(d.geom_xmat[g][:, 2, :]) * size, axis=-1)
    z = d.geom_xpos[g, 2] + (reach if top else -reach)
    fill = -jnp.inf if top else jnp.inf
    seg = jnp.asarray(ids.geom_object[g])
    op = jax.ops.segment_max if top else jax.ops.segment_min
    out = op(z, seg, num_segments=ids.n_objects)
    return jnp.where(jnp.isfinite(out), out, fill)


def _segment_ends(cfg: PrimitiveConfig, prim, p0, p1, rot, h0, h1, h_scene, hang):
    """[N_SEGMENTS, 4] end poses of every segment of either primitive."""
    x0, y0 = p0
    x1, y1 = p1
    travel = jnp.maximum(h_scene, jnp.maximum(h0, h1)) + hang + cfg.travel_clearance
    above0 = h0 + cfg.approach_height
    above1 = h1 + hang + cfg.approach_height
    pp = jnp.array([
        [x0, y0, jnp.maximum(above0, travel), 0.0],
        [x0, y0, h0 - cfg.descent_depth, 0.0],
        [x0, y0, travel, 0.0],
        [x1, y1, jnp.maximum(above1, travel), rot],
        [x1, y1, h1 + hang - cfg.descent_depth, rot],
        [x1, y1, travel, rot],
    ])
    # The push runs at push_height on the table, or where the descent touched something.
    push_z = jnp.maximum(cfg.push_height, 0.0)
    dx, dy = cfg.push_length * jnp.cos(rot), cfg.push_length * jnp.sin(rot)
    push = jnp.array([
        [x0, y0, jnp.maximum(above0, travel), 0.0],
        [x0, y0, push_z, 0.0],
        [x0 + dx, y0 + dy, push_z, 0.0],
        [x0 + dx, y0 + dy, travel, 0.0],
        [x0 + dx, y0 + dy, travel, 0.0],
        [x0 + dx, y0 + dy, travel, 0.0],
    ])
    return jnp.where(prim == PUSH, push, pp)


def run(scene: Scene, cfg: PrimitiveConfig, pstate: physics.PhysicsState, arm: ArmState,
        primitive, p0, p1, rot, h0, h1, h_scene, model=None, trace: bool = False):
    """Execute one primitive in one world.

    Args:
      scene: the compiled scene (static).
      cfg: primitive settings (static).
      pstate: physics state; arm: commanded arm state.
      primitive: int, PUSH or PICK_PLACE.
      p0: [2] world xy of the pick point or push start.
      p1: [2] world xy of the place point (ignored by push).
      rot: radians: place rotation of the held object, or push direction.
      h0, h1: heightmap heights (m) at p0 and p1; h_scene: highest point of the heightmap.
      model: the (possibly per-env resized) MJX model; ``scene.model`` if None.
      trace: also return qpos after every control step, [T, nq] (for movies and debugging).
    Returns:
      (pstate, arm, PrimitiveResult), plus the trace if asked for.
    """
    model = scene.model if model is None else model
    ids = scene.ids
    steps = cfg.segment_steps(scene.config.timestep)
    bounds = jnp.asarray(np.cumsum(steps, axis=1))  # [2, S] end (exclusive) of each segment
    n_total = int(np.max(np.sum(steps, axis=1)))
    control_dt = cfg.control_dt(scene.config.timestep)
    prim = jnp.asarray(primitive, jnp.int32)
    p0 = jnp.asarray(p0, jnp.float32)
    p1 = jnp.asarray(p1, jnp.float32)
    rot = ws.wrap_angle(jnp.asarray(rot, jnp.float32))
    top0 = object_top_heights(scene, pstate, model)
    modes = jnp.where(prim == PUSH,
                      jnp.array([0, _DESCEND_CUP, 0, 0, 0, 0]),
                      jnp.array([0, _DESCEND_CUP, 0, 0, _DESCEND_HELD, 0]))
    kinematic = jnp.asarray(cfg.kinematic_segments())[prim]  # [N_SEGMENTS] bool

    def control(carry: _Carry, t):
        seg_b = bounds[prim]
        seg = jnp.minimum(jnp.searchsorted(seg_b, t, side="right"), N_SEGMENTS - 1)
        new_seg = seg != carry.seg
        seg_start = jnp.where(new_seg, carry.arm.pose_cmd, carry.seg_start)
        latched = jnp.where(new_seg, False, carry.latched)
        pst = carry.pstate
        # Segment 5 of pick&place starts by releasing the held object.
        release_now = new_seg & (seg == 5) & (prim == PICK_PLACE)
        placed = carry.placed | (release_now & (carry.held >= 0))
        pst = jax.lax.cond(release_now, suction.release, lambda s: s, pst)

        ends = _segment_ends(cfg, prim, p0, p1, rot, h0, h1, h_scene, carry.hang)
        start_t = jnp.where(seg > 0, seg_b[jnp.maximum(seg - 1, 0)], 0)
        dur = jnp.maximum(seg_b[seg] - start_t, 1)
        frac = jnp.clip((t - start_t + 1) / dur, 0.0, 1.0)
        s = frac * frac * (3.0 - 2.0 * frac)  # smooth start and stop
        target = seg_start + s * (ends[seg] - seg_start)
        # A kinematic segment holds its end pose from its first control step on.
        kin = kinematic[seg]
        target = jnp.where(kin, ends[seg], target)
        target = jnp.where(latched, carry.arm.pose_cmd, target)

        q, err = kinematics.ik_down(target[:3], target[3], carry.arm.q_cmd)
        q_vel = jnp.where(kin, 0.0, (q - carry.arm.q_cmd) / control_dt)
        pst = jax.lax.cond(kin & new_seg, lambda s: kinematic_move(scene, s, q), lambda s: s, pst)
        ctrl = jnp.zeros(model.nu).at[ids.arm_actuators].set(kinematics.servo_ctrl(q, q_vel))
        pst = physics.step(model, pst, ctrl, cfg.control_substeps)

        # Contact checks for descents.
        mode = modes[seg]
        cup_hit = suction.cup_touches_anything(ids, pst)
        held_hit = suction.object_touches_other(ids, pst, carry.held)
        hit = ((mode == _DESCEND_CUP) & cup_hit) | ((mode == _DESCEND_HELD) & (held_hit | cup_hit))
        latch_now = hit & ~latched
        measured = tip_pose(scene, pst)
        pose_cmd = jnp.where(latch_now, target.at[2].set(measured[2]), target)
        # Suction on at the first contact of the pick descent, if a graspable object is touched.
        grasp = latch_now & (mode == _DESCEND_CUP) & (prim == PICK_PLACE) & (carry.held < 0)
        touching = suction.touching_objects(ids, pst, ids.cup_geom) & jnp.asarray(ids.weld >= 0)
        obj = jnp.where(jnp.any(touching), jnp.argmax(touching), -1).astype(jnp.int32)
        pst = suction.activate(ids, pst, obj, grasp)
        held = jnp.where(grasp & (obj >= 0), obj, carry.held)
        bottom = object_bottom_heights(scene, pst, model)[jnp.maximum(obj, 0)]
        hang = jnp.where(grasp & (obj >= 0), jnp.maximum(measured[2] - bottom, 0.0), carry.hang)
        # Picked = still held at the end of the lift (segment 2).
        end_of_lift = (prim == PICK_PLACE) & (seg == 2) & (t == seg_b[2] - 1)
        still = suction.held_object(ids, pst) >= 0
        picked = jnp.where(end_of_lift, still, carry.picked)
        lift_bottom = object_bottom_heights(scene, pst, model)[jnp.maximum(held, 0)]
        lift_height = jnp.where(end_of_lift & still, lift_bottom, carry.lift_height)
        new = _Carry(
            pstate=pst,
            arm=ArmState(q_cmd=q, pose_cmd=pose_cmd),
            seg=seg,
            seg_start=seg_start,
            latched=latched | latch_now,
            hang=hang,
            picked=picked,
            lift_height=lift_height,
            placed=placed,
            held=held,
            ik_error=jnp.maximum(carry.ik_error, err),
        )
        return new, (pst.data.qpos if trace else None)

    carry0 = _Carry(
        pstate=pstate,
        arm=arm,
        seg=jnp.int32(-1),
        seg_start=arm.pose_cmd,
        latched=jnp.bool_(False),
        hang=jnp.float32(0.0),
        picked=jnp.bool_(False),
        lift_height=jnp.float32(0.0),
        placed=jnp.bool_(False),
        held=jnp.int32(-1),
        ik_error=jnp.float32(0.0),
    )
    carry, qpos_trace = jax.lax.scan(control, carry0, jnp.arange(n_total))
    # Anything still held (e.g. the place descent never finished) is released before settling.
    pst = suction.release(carry.pstate)
    pst, n_settle = settle(scene, cfg, pst, carry.arm, model)
    top1 = object_top_heights(scene, pst, model)
    free = jnp.asarray(ids.free)
    lowered = jnp.any(free & (top0 - top1 > cfg.lowered_threshold))
    placed = carry.placed & carry.picked
    result = PrimitiveResult(
        picked=carry.picked,
        placed=placed,
        held_object=carry.held,
        lift_height=carry.lift_height,
        lowered=lowered,
        ik_error=carry.ik_error,
        physics_steps=jnp.int32(n_total * cfg.control_substeps) + n_settle * cfg.control_substeps,
    )
    if trace:
        return pst, carry.arm, result, qpos_trace
    return pst, carry.arm, result


def kinematic_move(scene: Scene, pstate: physics.PhysicsState, q) -> physics.PhysicsState:
    """Set the arm at joint angles ``q`` [6], at rest; a held object moves rigidly with the tip.

    The held object (an active weld) keeps its pose relative to the suction tip: it is turned
    about world z by the tip's yaw change and carried with the tip (top-down poses, as
    ``kinematics.ik_down`` gives). Poses are read from ``data.xpos`` / ``site_xpos``, which
    describe one configuration (the last step's), so the offset kept is the current one.
    Nothing else moves; the next physics step recomputes contacts.
    """
    ids = scene.ids
    d = pstate.data
    qpos = d.qpos.at[ids.arm_qpos_adr].set(q)
    qvel = d.qvel.at[ids.arm_dof_adr].set(0.0)
    if np.any(ids.weld >= 0):
        held = suction.held_object(ids, pstate)
        o = jnp.maximum(held, 0)
        tip_old = d.site_xpos[ids.tip_site]
        yaw_old = kinematics.tool_yaw(d.site_xmat[ids.tip_site])
        tip_new, rot_new = kinematics.forward(q)
        turn = kinematics.tool_yaw(rot_new) - yaw_old
        c, s = jnp.cos(turn), jnp.sin(turn)
        body = jnp.asarray(ids.body)[o]
        off = d.xpos[body] - tip_old
        pos = tip_new + jnp.array([c * off[0] - s * off[1], s * off[0] + c * off[1], off[2]])
        quat = suction.quat_mul(layout.yaw_quat(turn), d.xquat[body])
        pose = jnp.concatenate([pos, quat / jnp.linalg.norm(quat)])
        adr = jnp.asarray(ids.qpos_adr)[o] + jnp.arange(7)
        dof = jnp.asarray(ids.dof_adr)[o] + jnp.arange(6)
        moved = held >= 0
        qpos = jnp.where(moved, qpos.at[adr].set(pose.astype(qpos.dtype)), qpos)
        qvel = jnp.where(moved, qvel.at[dof].set(0.0), qvel)
    return pstate.replace(data=d.replace(qpos=qpos, qvel=qvel))


def max_object_speed(scene: Scene, pstate: physics.PhysicsState) -> jax.Array:
    """Largest linear speed (m/s) of any free object: scalar."""
    ids = scene.ids
    adr = ids.dof_adr[ids.free]
    if adr.size == 0:
        return jnp.float32(0.0)
    v = pstate.data.qvel[adr[:, None] + np.arange(3)[None, :]]
    return jnp.max(jnp.linalg.norm(v, axis=-1))


def settle(scene: Scene, cfg: PrimitiveConfig, pstate, arm: ArmState, model=None):
    """Hold the arm and step until objects are slower than ``settle_speed`` or the cap.

    Returns (pstate, number of control steps taken).
    """
    model = scene.model if model is None else model
    ctrl = jnp.zeros(model.nu).at[scene.ids.arm_actuators].set(arm.q_cmd)

    def cond(c):
        i, pst = c
        return (i < cfg.settle_steps) & ((i < 2) | (max_object_speed(scene, pst) > cfg.settle_speed))

    def body(c):
        i, pst = c
        return i + 1, physics.step(model, pst, ctrl, cfg.control_substeps)

    n, pstate = jax.lax.while_loop(cond, body, (jnp.int32(0), pstate))
    return pstate, n
