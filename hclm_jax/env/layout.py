"""Initial layouts: collision-free random poses, written into a physics state.

``sample_positions`` places objects one after another, each at the first of ``tries`` random
candidates that keeps a clearance from the objects placed before it (a fixed-length loop: no
unbounded rejection sampling). ``apply_layout`` writes poses of free objects into ``qpos`` and of
static objects into ``mocap_pos/mocap_quat``; unplaced objects stay parked.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hclm_jax.env import physics
from hclm_jax.env.scene import Scene


@struct.dataclass
class Layout:
    """Poses of every object of the pool (N objects).

    Attributes:
      pos: [N, 3] body positions (parked objects at their parking spot).
      quat: [N, 4] body orientations (w, x, y, z).
    """

    pos: jax.Array
    quat: jax.Array


def yaw_quat(yaw):
    """Quaternion [..., 4] (w, x, y, z) of a rotation by ``yaw`` about world z."""
    half = 0.5 * jnp.asarray(yaw)
    return jnp.stack([jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.sin(half)], -1)


def sample_positions(key, radii, low, high, tries: int = 64, placed=None, placed_radii=None):
    """Collision-free xy positions for N discs, sampled uniformly in a rectangle.

    Args:
      key: PRNG key.
      radii: [N] clearance radius of each object (m).
      low, high: [2] corners of the sampling rectangle for the centres (per object: [N, 2]).
      tries: candidates per object.
      placed: [M, 2] centres that are already occupied (or None).
      placed_radii: [M] their radii.
    Returns:
      (xy [N, 2], ok [N] bool): ok is False where no candidate was free (that object should be
      treated as not placed by the caller).
    """
    radii = jnp.asarray(radii, jnp.float32)
    n = radii.shape[0]
    low = jnp.broadcast_to(jnp.asarray(low, jnp.float32), (n, 2))
    high = jnp.broadcast_to(jnp.asarray(high, jnp.float32), (n, 2))
    if placed is None:
        placed = jnp.zeros((0, 2), jnp.float32)
        placed_radii = jnp.zeros((0,), jnp.float32)
    m = placed.shape[0]
    centres = jnp.concatenate([jnp.asarray(placed, jnp.float32), jnp.full((n, 2), 1e3, jnp.float32)])
    all_r = jnp.concatenate([jnp.asarray(placed_radii, jnp.float32), radii])
    keys = jax.random.split(key, n)

    def place(i, carry):
        centres, ok = carry
        cand = jax.random.uniform(keys[i], (tries, 2), minval=low[i], maxval=high[i])
        dist = jnp.linalg.norm(cand[:, None, :] - centres[None, :, :], axis=-1)
        clear = jnp.all(dist >= radii[i] + all_r[None, :], axis=1)
        j = jnp.argmax(clear)
        good = clear[j]
        xy = jnp.where(good, cand[j], 1e3)
        return centres.at[m + i].set(xy), ok.at[i].set(good)

    centres, ok = jax.lax.fori_loop(0, n, place, (centres, jnp.zeros(n, bool)))
    return centres[m:], ok


def parked_layout(scene: Scene) -> Layout:
    """Every object at its parking spot, unrotated."""
    n = scene.ids.n_objects
    return Layout(pos=jnp.asarray(scene.ids.park_pos, jnp.float32),
                  quat=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1)))


def apply_layout(scene: Scene, pstate: physics.PhysicsState, layout: Layout) -> physics.PhysicsState:
    """Write ``layout`` into positions (free objects: qpos, zero velocity; static: mocap)."""
    ids = scene.ids
    d = pstate.data
    qpos, qvel = d.qpos, d.qvel
    free = np.nonzero(ids.free)[0]
    if free.size:
        adr = ids.qpos_adr[free][:, None] + np.arange(7)[None, :]
        qpos = qpos.at[adr].set(jnp.concatenate([layout.pos[free], layout.quat[free]], axis=1))
        dof = ids.dof_adr[free][:, None] + np.arange(6)[None, :]
        qvel = qvel.at[dof].set(0.0)
    mocap_pos, mocap_quat = d.mocap_pos, d.mocap_quat
    static = np.nonzero(~ids.free)[0]
    if static.size:
        mocap_pos = mocap_pos.at[ids.mocap[static]].set(layout.pos[static])
        mocap_quat = mocap_quat.at[ids.mocap[static]].set(layout.quat[static])
    return pstate.replace(data=d.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap_pos, mocap_quat=mocap_quat))


def object_poses(scene: Scene, pstate: physics.PhysicsState) -> Layout:
    """Current poses of every object (free: from qpos; static: from mocap)."""
    ids = scene.ids
    d = pstate.data
    return Layout(pos=d.xpos[ids.body], quat=d.xquat[ids.body])
