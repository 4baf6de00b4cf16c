"""The environment API: pure ``reset(key)`` and ``step(state, action)`` for one world of a task.

Batching is added once, at the edge: ``BatchedEnv`` vmaps and jits both. An action is
(primitive, pixel, pixel, angle bin) in the workspace's pixel coordinates (``workspace``):

- ``Action.primitive``: 0 = push, 1 = pick&place;
- ``Action.p0``: [2] (row u, column v) of the pick point or the push start;
- ``Action.p1``: [2] (u, v) of the place point (ignored by a push);
- ``Action.rot``: angle bin, of ``workspace.PUSH_ROTATIONS`` (12) bins for a push (push
  direction) or of ``workspace.PLACE_ROTATIONS`` (36) for pick&place (rotation of the held
  object between pick and place, Transporter's convention with one pick rotation).

Out-of-range actions are rejected by ``check_action`` with a clear error outside ``jit`` (the
batched wrapper calls it on concrete actions) and clipped and flagged (``info["action_clipped"]``)
inside.

Per-env model fields (box sizes, colours, masses) live in the state (``ModelFields``), so one
compiled step serves every env of a batch.
"""
from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from hclm_jax import config_checks as check
from hclm_jax import sharding
from hclm_jax import workspace as ws
from hclm_jax.env.reward import stp_reward
from hclm_jax.env import heightmap, kinematics, layout, physics, primitives
from hclm_jax.env.scene import Scene, SceneConfig, build_scene
from hclm_jax.env.task import Task

PUSH, PICK_PLACE = primitives.PUSH, primitives.PICK_PLACE
PRIMITIVE_NAMES = ("push", "pick_place")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Environment settings.

    Attributes:
      primitive: timing and geometry of the primitives.
      mat_rgb: colour of the workspace mat in the heightmap.
      success_threshold: progress above this ends the episode as a success (DESIGN: 0.99; in
        [0, 1]).
      push_reward_weight: W(push) of the STP reward (paper section IV-D: 0.75).
      pick_place_reward_weight: W(pick&place) of the STP reward (paper: 1).
      task_failure_reward: the reward of an action that makes the task unrecoverable (a target
        object left the workspace: ``Task.failed``), in place of the STP reward (ours; the
        paper gives no value: -1 is STP's largest regress, the whole task lost). Without it a
        push that shoves the target off the table "lowered an object" and earned +0.75, and
        the push option learned to do that (docs/design-notes.md "Task failure reward").
      guard_max_speed: an object faster than this (m/s, > 0) marks the physics as failed.
      guard_max_distance: an object farther than this (m, > 0) from the origin marks it failed.
    """

    primitive: primitives.PrimitiveConfig = primitives.PrimitiveConfig()
    mat_rgb: tuple[int, int, int] = heightmap.DEFAULT_MAT_RGB
    success_threshold: float = 0.99
    push_reward_weight: float = 0.75
    pick_place_reward_weight: float = 1.0
    task_failure_reward: float = -1.0
    guard_max_speed: float = 10.0
    guard_max_distance: float = 5.0

    def __post_init__(self):
        check.in_range(self, "success_threshold", 0, 1)
        check.above(self, "guard_max_speed", 0, unit="m/s")
        check.above(self, "guard_max_distance", 0, unit="m")


@struct.dataclass
class Action:
    """One action (add a leading axis [B] for a batch): see the module docstring."""

    primitive: jax.Array  # int32 []
    p0: jax.Array  # int32 [2]
    p1: jax.Array  # int32 [2]
    rot: jax.Array  # int32 []

    @staticmethod
    def make(primitive, p0, p1=(0, 0), rot=0) -> "Action":
        return Action(
            primitive=jnp.asarray(primitive, jnp.int32),
            p0=jnp.asarray(p0, jnp.int32),
            p1=jnp.asarray(p1, jnp.int32),
            rot=jnp.asarray(rot, jnp.int32),
        )


@struct.dataclass
class ModelFields:
    """Per-env model fields (G geoms, Nb bodies); ``apply`` swaps them into the MJX model."""

    geom_size: jax.Array  # [G, 3]
    geom_pos: jax.Array  # [G, 3]
    geom_rbound: jax.Array  # [G]
    geom_aabb: jax.Array  # [G, 6]
    geom_rgba: jax.Array  # [G, 4]
    body_mass: jax.Array  # [Nb]
    body_inertia: jax.Array  # [Nb, 3]

    @staticmethod
    def from_model(model: mjx.Model) -> "ModelFields":
        return ModelFields(**{f.name: jnp.asarray(getattr(model, f.name)) for f in dataclasses.fields(ModelFields)})

    def apply(self, model: mjx.Model) -> mjx.Model:
        return model.replace(**{f.name: getattr(self, f.name) for f in dataclasses.fields(ModelFields)})


@struct.dataclass
class EnvState:
    """State of one world.

    Attributes:
      pstate: physics state.
      arm: commanded arm (joint targets and the tip pose they were solved for).
      fields: per-env model fields.
      obs: heightmap after the last reset or step.
      goal: the task's goal pytree for this episode.
      progress: float32 task progress in [0, 1].
      reward: float32 STP reward of the last step (0 after reset).
      done: bool, the episode has ended (success, max steps, failure or physics failure).
      success: bool, progress passed the success threshold.
      steps: int32 number of primitives executed since reset.
      info: flat dict of scalars from the last step (see ``Env.step``).
    """

    pstate: physics.PhysicsState
    arm: primitives.ArmState
    fields: ModelFields
    obs: heightmap.Heightmap
    goal: object
    progress: jax.Array
    reward: jax.Array
    done: jax.Array
    success: jax.Array
    steps: jax.Array
    info: dict


def check_action(action: Action) -> None:
    """Raise ``ValueError`` naming the problem if a concrete (batch of) action is out of range."""
    prim = np.asarray(action.primitive)
    p0, p1, rot = np.asarray(action.p0), np.asarray(action.p1), np.asarray(action.rot)
    if p0.shape[-1:] != (2,) or p1.shape[-1:] != (2,):
        raise ValueError(f"Action.p0/p1 must be (row, column) pairs [..., 2], got {p0.shape} and {p1.shape}")
    if not np.isin(prim, (PUSH, PICK_PLACE)).all():
        raise ValueError(f"Action.primitive must be 0 (push) or 1 (pick&place), got {np.unique(prim)}")
    for name, p, used in (("p0", p0, np.ones_like(prim, bool)), ("p1", p1, prim == PICK_PLACE)):
        bad = used & ~np.asarray(ws.pixel_in_image(p[..., 0], p[..., 1]))
        if bad.any():
            raise ValueError(
                f"Action.{name} {p[bad][0].tolist()} is outside the {ws.HEIGHT}x{ws.WIDTH} heightmap "
                f"(rows 0..{ws.HEIGHT - 1}, columns 0..{ws.WIDTH - 1})"
            )
    n_bins = np.where(prim == PUSH, ws.PUSH_ROTATIONS, ws.PLACE_ROTATIONS)
    if ((rot < 0) | (rot >= n_bins)).any():
        raise ValueError(
            f"Action.rot must be in [0, {ws.PUSH_ROTATIONS}) for a push and [0, {ws.PLACE_ROTATIONS}) "
            f"for pick&place, got {rot.tolist()}"
        )


def clip_action(action: Action) -> tuple[Action, jax.Array]:
    """Clip an action into range inside ``jit``: (clipped action, bool [] whether it changed)."""
    prim = jnp.clip(action.primitive, 0, 1)
    lim = jnp.array([ws.HEIGHT - 1, ws.WIDTH - 1])
    p0 = jnp.clip(action.p0, 0, lim)
    p1 = jnp.clip(action.p1, 0, lim)
    n_bins = jnp.where(prim == PUSH, ws.PUSH_ROTATIONS, ws.PLACE_ROTATIONS)
    rot = jnp.clip(action.rot, 0, n_bins - 1)
    changed = (
        (prim != action.primitive) | jnp.any(p0 != action.p0) | (rot != action.rot)
        | ((prim == PICK_PLACE) & jnp.any(p1 != action.p1))
    )
    return Action(primitive=prim, p0=p0, p1=p1, rot=rot), changed


def physics_settings(task: Task, config: EnvConfig, scene_config: SceneConfig | None = None
                     ) -> tuple[SceneConfig, primitives.PrimitiveConfig]:
    """The scene settings and primitive settings a task's env runs with: ``scene_config``
    (``SceneConfig()`` if None) with its timestep divided by ``task.timestep_divisor`` d, and
    ``config.primitive`` with d times its ``control_substeps``, so that a control step lasts as
    long as it does with d = 1 and every count of control steps (schedules, settling) means the
    same time."""
    scene_config = SceneConfig() if scene_config is None else scene_config
    d = task.timestep_divisor
    if d == 1:
        return scene_config, config.primitive
    return (dataclasses.replace(scene_config, timestep=scene_config.timestep / d),
            dataclasses.replace(config.primitive,
                                control_substeps=config.primitive.control_substeps * d))


class Env:
    """One world of a task; all methods are pure functions of their arguments.

    Args:
      task: the task (object pool, layouts, progress, oracle).
      config: environment settings; ``EnvConfig()`` if None.
      scene_config: physics settings of the scene; ``SceneConfig()`` if None. Its timestep is
        divided by ``task.timestep_divisor`` (``physics_settings``).
      scene: an already built scene for ``task.pool`` (built from it if None; its timestep is
        taken as it is).

    ``config`` stays as given; ``primitive_config`` is what the primitives run with (its
    ``control_substeps`` times the task's timestep divisor).
    """

    def __init__(self, task: Task, config: EnvConfig | None = None,
                 scene_config: SceneConfig | None = None, scene: Scene | None = None):
        self.task = task
        self.config = EnvConfig() if config is None else config
        scene_config, self.primitive_config = physics_settings(task, self.config, scene_config)
        self.scene = build_scene(task.pool, scene_config) if scene is None else scene
        scene = self.scene
        ids = scene.ids
        bound = np.array(scene.mj_model.geom_size, dtype=np.float64)
        for template, extent in (task.max_half_extent or {}).items():
            for obj in ids.objects_of(template):
                bound[ids.object_geoms[obj]] = np.maximum(bound[ids.object_geoms[obj]], extent)
        self.render_spec = heightmap.make_render_spec(
            ids.rendered_geoms, bound[ids.rendered_geoms], mat_rgb=self.config.mat_rgb
        )
        self._geom_segid = jnp.asarray(ids.geom_object)
        self._default_fields = ModelFields.from_model(scene.model)

    # -- helpers ---------------------------------------------------------------------------
    def model_for(self, state: EnvState) -> mjx.Model:
        """The MJX model with this env's fields swapped in."""
        return state.fields.apply(self.scene.model)

    def observe(self, pstate: physics.PhysicsState, fields: ModelFields) -> heightmap.Heightmap:
        """Heightmap of a physics state (robot excluded)."""
        return heightmap.render_from_data(
            self.render_spec, fields.apply(self.scene.model), pstate.data, self._geom_segid
        )

    def _home_arm(self, pstate: physics.PhysicsState) -> tuple[physics.PhysicsState, primitives.ArmState]:
        ids = self.scene.ids
        q = jnp.asarray(kinematics.HOME_Q, jnp.float32)
        d = pstate.data
        qpos = d.qpos.at[ids.arm_qpos_adr].set(q)
        qvel = d.qvel.at[ids.arm_dof_adr].set(0.0)
        ctrl = d.ctrl.at[ids.arm_actuators].set(q)
        pstate = pstate.replace(data=d.replace(qpos=qpos, qvel=qvel, ctrl=ctrl))
        tip, _ = kinematics.forward(q)
        pose = jnp.concatenate([tip, jnp.array([kinematics.HOME_YAW])]).astype(jnp.float32)
        return pstate, primitives.ArmState(q_cmd=q, pose_cmd=pose)

    @staticmethod
    def _empty_info() -> dict:
        z = jnp.float32(0.0)
        f = jnp.bool_(False)
        return {
            "picked": f, "placed": f, "lowered": f, "held_object": jnp.int32(-1), "lift_height": z,
            "ik_error": z, "physics_steps": jnp.int32(0), "action_clipped": f,
            "physics_failed": f, "task_failed": f, "action_succeeded": f,
        }

    # -- API ---------------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> EnvState:
        """A new episode drawn from ``key``."""
        lay, fields, goal = self.task.init(key, self.scene, self._default_fields)
        return self.reset_to(lay, fields, goal)

    def reset_to(self, lay: layout.Layout, fields: ModelFields | None = None, goal=()) -> EnvState:
        """An episode starting from a given layout (arm at home); default fields if None."""
        fields = self._default_fields if fields is None else fields
        m = fields.apply(self.scene.model)
        pstate = physics.init(m)
        pstate = layout.apply_layout(self.scene, pstate, lay)
        pstate, arm = self._home_arm(pstate)
        pstate = physics.forward(m, pstate)
        if self.task.reset_settle_steps:
            cfg = dataclasses.replace(self.primitive_config, settle_steps=self.task.reset_settle_steps)
            pstate, _ = primitives.settle(self.scene, cfg, pstate, arm, m)
        progress = self.task.progress(self.scene, pstate, fields, goal)
        return EnvState(
            pstate=pstate, arm=arm, fields=fields, obs=self.observe(pstate, fields), goal=goal,
            progress=jnp.asarray(progress, jnp.float32), reward=jnp.float32(0.0),
            done=jnp.bool_(False), success=progress > self.config.success_threshold,
            steps=jnp.int32(0), info=self._empty_info(),
        )

    def step(self, state: EnvState, action: Action) -> EnvState:
        """Execute one primitive and observe the result.

        ``info`` holds: picked, placed, held_object, lift_height (bottom of the held object above
        the table at the end of the lift, m), lowered (a push lowered some object),
        ik_error (worst IK error on the path, m), physics_steps, action_clipped, physics_failed
        (non-finite or exploded state: ends the episode), task_failed (unrecoverable),
        action_succeeded (push: lowered an object; pick&place: progress went up; never on a
        step that failed the task).
        The STP reward (paper section IV-D) is ``progress_t - progress_tm1`` when progress fell,
        else W(a) if the action succeeded, else 0; a step that fails the task (a target left the
        workspace) gets ``EnvConfig.task_failure_reward`` instead.
        """
        return self._step(state, action, trace=False)

    def step_with_trace(self, state: EnvState, action: Action):
        """``step`` that also returns qpos after every control step, [T, nq] (for movies)."""
        return self._step(state, action, trace=True)

    def _step(self, state: EnvState, action: Action, trace: bool):
        action, clipped = clip_action(action)
        m = self.model_for(state)
        h = state.obs.height
        x0, y0 = ws.pixel_to_xy(action.p0[0], action.p0[1])
        x1, y1 = ws.pixel_to_xy(action.p1[0], action.p1[1])
        n_bins = jnp.where(action.primitive == PUSH, ws.PUSH_ROTATIONS, ws.PLACE_ROTATIONS)
        rot = action.rot * (2.0 * jnp.pi / n_bins)
        out = primitives.run(
            self.scene, self.primitive_config, state.pstate, state.arm, action.primitive,
            jnp.stack([x0, y0]), jnp.stack([x1, y1]), rot,
            h[action.p0[0], action.p0[1]], h[action.p1[0], action.p1[1]], jnp.max(h), m,
            trace=trace,
        )
        pstate, arm, res = out[:3]
        failed = self._physics_failed(pstate)
        progress = jnp.asarray(self.task.progress(self.scene, pstate, state.fields, state.goal), jnp.float32)
        is_push = action.primitive == PUSH
        task_failed = self.task.failed(self.scene, pstate, state.goal)
        ok = jnp.where(is_push, res.lowered, progress > state.progress) & ~task_failed
        reward = stp_reward(state.progress, progress, is_push, ok,
                            self.config.push_reward_weight, self.config.pick_place_reward_weight)
        reward = jnp.where(task_failed, jnp.float32(self.config.task_failure_reward), reward)
        success = progress > self.config.success_threshold
        steps = state.steps + 1
        done = success | (steps >= self.task.max_steps) | task_failed | failed
        info = {
            "picked": res.picked, "placed": res.placed, "lowered": res.lowered,
            "held_object": res.held_object, "lift_height": res.lift_height, "ik_error": res.ik_error,
            "physics_steps": res.physics_steps, "action_clipped": clipped, "physics_failed": failed,
            "task_failed": task_failed, "action_succeeded": ok,
        }
        new = state.replace(
            pstate=pstate, arm=arm, obs=self.observe(pstate, state.fields), progress=progress,
            reward=reward, done=done, success=success, steps=steps, info=info,
        )
        return (new, out[3]) if trace else new

    def _physics_failed(self, pstate: physics.PhysicsState) -> jax.Array:
        d = pstate.data
        ids = self.scene.ids
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        far = jnp.any(jnp.linalg.norm(d.xpos[ids.body], axis=-1) > self.config.guard_max_distance)
        fast = primitives.max_object_speed(self.scene, pstate) > self.config.guard_max_speed
        return ~finite | far | fast


class BatchedEnv:
    """``Env`` vmapped over a leading batch axis and jitted: the edge where batching is added."""

    def __init__(self, env: Env):
        self.env = env
        self._reset = jax.jit(sharding.map_worlds(env.reset))
        self._step = jax.jit(sharding.map_worlds(env.step))

    def reset(self, keys: jax.Array) -> EnvState:
        """keys [B, ...] -> batched state, its worlds split over the local devices
        (``sharding.shard_worlds``; the step keeps that layout)."""
        return self._reset(sharding.shard_worlds(keys))

    def step(self, state: EnvState, action: Action, check: bool = True) -> EnvState:
        """Batched step; concrete actions are checked first (``check_action``) unless told not to."""
        if check and not isinstance(action.primitive, jax.core.Tracer):
            check_action(action)
        return self._step(state, action)
