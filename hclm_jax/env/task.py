"""The task protocol: what a task adds to a scene (DESIGN section 6).

A task names its object pool, draws each episode's initial layout and goal, measures progress
(Ravens' cumulative reward in [0, 1]), says when an episode failed beyond recovery, and offers a
scripted oracle. ``Env`` (``hclm_jax.env.env``) turns a task into pure ``reset``/``step``
functions; the STP reward (paper section IV-D) is computed there from the task's progress.

Every method is a pure function of its arguments (no Python state changes), traced under
``jit``/``vmap``. The goal is any pytree the task chooses (target poses, which objects matter).
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hclm_jax import workspace as ws
from hclm_jax.env import layout
from hclm_jax.env.scene import Scene

Goal = Any


@struct.dataclass
class OracleAction:
    """What an oracle proposes: a pick&place (``p0`` pick pixel, ``p1`` place pixel, ``rot`` of
    ``workspace.PLACE_ROTATIONS`` bins) and whether it saw a target at all (``valid``: False
    means "no visible target", and the action must not be executed blindly)."""

    p0: jax.Array
    p1: jax.Array
    rot: jax.Array
    valid: jax.Array


class Task:
    """Base class of every task. Subclasses set ``name``, ``pool``, ``max_steps`` and override
    ``init`` (and usually ``progress``, ``failed``, ``oracle``).

    Attributes:
      name: registry name (``cluttered-`` prefix for cluttered versions).
      pool: (template, count) pairs of the scene's object pool.
      max_steps: episode length limit (primitives).
      reset_settle_steps: control steps of settling after the layout (drops need it).
      max_half_extent: {template: bound on its geoms' half sizes over all episodes} for
        templates whose sizes change per episode (the heightmap's windows depend on it).
      timestep_divisor: the task's physics runs at ``SceneConfig.timestep`` / this, with this
        many times ``PrimitiveConfig.control_substeps`` physics steps per control step, so
        control steps and every schedule counted in them are unchanged (``Env`` applies it).
        Tasks built from a ``TaskConfig`` take its ``timestep_divisor``.
    """

    name: str = "task"
    pool: tuple[tuple[str, int], ...] = ()
    max_steps: int = 10
    reset_settle_steps: int = 0
    max_half_extent: dict | None = None

    @property
    def timestep_divisor(self) -> int:
        return int(getattr(getattr(self, "config", None), "timestep_divisor", 1))

    def init(self, key: jax.Array, scene: Scene, fields) -> tuple[layout.Layout, Any, Goal]:
        """Draw an episode: (layout, model fields, goal)."""
        raise NotImplementedError

    def progress(self, scene: Scene, pstate, fields, goal: Goal) -> jax.Array:
        """Task progress in [0, 1] (float32 []). The base task has no goal: always 0."""
        return jnp.float32(0.0)

    def failed(self, scene: Scene, pstate, goal: Goal) -> jax.Array:
        """Unrecoverable failure (bool []); the base task never fails (tasks check that their target
        objects stay in the workspace with ``free_objects_left_workspace``)."""
        return jnp.bool_(False)

    def oracle(self, key: jax.Array, scene: Scene, pstate, fields, obs, goal: Goal) -> OracleAction:
        """Scripted pick&place from privileged state; the base task has none."""
        raise NotImplementedError(f"task {self.name!r} has no oracle")


def free_objects_left_workspace(scene: Scene, pstate, objects: np.ndarray, margin: float = 0.0) -> jax.Array:
    """True if any of ``objects`` (indices) has its centre outside the workspace xy bounds."""
    if len(objects) == 0:
        return jnp.bool_(False)
    xy = pstate.data.xpos[scene.ids.body[np.asarray(objects)], :2]
    inside = ws.xy_in_workspace(xy[:, 0], xy[:, 1])
    return ~jnp.all(inside)


class BlocksTask(Task):
    """Loose 4 cm blocks at random collision-free poses: the simulator's test and benchmark scene.

    ``n_blocks`` blocks in the pool, the first ``n_active`` placed in the workspace (at least
    ``margin`` from its edges, ``clearance`` between centres), the rest parked. No goal.
    """

    def __init__(self, n_blocks: int = 12, n_active: int | None = None, margin: float = 0.05,
                 clearance: float = 0.035, max_steps: int = 10):
        self.name = f"blocks-{n_blocks}"
        self.pool = (("block", n_blocks),)
        self.n_active = n_blocks if n_active is None else n_active
        if not 0 <= self.n_active <= n_blocks:
            raise ValueError(f"n_active must be in [0, {n_blocks}], got {self.n_active}")
        self.margin, self.clearance, self.max_steps = margin, clearance, max_steps

    def init(self, key, scene, fields):
        k_xy, k_yaw = jax.random.split(key)
        ids = scene.ids
        free = np.nonzero(ids.free)[0][: self.n_active]
        lo = jnp.array([ws.X_BOUNDS[0] + self.margin, ws.Y_BOUNDS[0] + self.margin])
        hi = jnp.array([ws.X_BOUNDS[1] - self.margin, ws.Y_BOUNDS[1] - self.margin])
        xy, ok = layout.sample_positions(k_xy, jnp.full(len(free), self.clearance), lo, hi)
        base = layout.parked_layout(scene)
        z = jnp.asarray(ids.park_pos[free, 2], jnp.float32)
        pos = jnp.where(ok[:, None], jnp.concatenate([xy, z[:, None]], 1), base.pos[free])
        yaw = jax.random.uniform(k_yaw, (len(free),), minval=-jnp.pi, maxval=jnp.pi)
        quat = jnp.where(ok[:, None], layout.yaw_quat(yaw), base.quat[free])
        lay = layout.Layout(pos=base.pos.at[free].set(pos), quat=base.quat.at[free].set(quat))
        return lay, fields, ()
