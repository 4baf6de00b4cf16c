"""Weld-based suction (DESIGN section 4).

One weld equality per graspable (free) object, from the cup body to the object, all inactive at
reset. Activation sets that weld's relative pose to the current cup-to-object pose (no snapping)
and switches it on through the env's ``eq_active``; release switches every weld off.

Ravens' rule: while descending, the cup touching a graspable object activates that object's weld;
touching the table or a static object activates nothing (the pick then fails).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax.env import physics
from hclm_jax.env.scene import SceneIds

TOUCH_TOLERANCE = 0.002  # m: a candidate contact within this distance counts as touching


def _quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_mul(a, b):
    w1, x1, y1, z1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def touching_objects(ids: SceneIds, state: physics.PhysicsState, geom: int,
                     tolerance: float = TOUCH_TOLERANCE) -> jax.Array:
    """Objects touching one geom: [N] bool (index = object index)."""
    pairs, dist = physics.contacts(state)
    geom_object = jnp.asarray(ids.geom_object)
    near = dist <= tolerance
    other = jnp.where(pairs[:, 0] == geom, pairs[:, 1], jnp.where(pairs[:, 1] == geom, pairs[:, 0], -1))
    obj = jnp.where((other >= 0) & near, geom_object[jnp.maximum(other, 0)], -1)
    # Non-objects (table, robot) must be dropped: -1 would wrap to the last object.
    obj = jnp.where(obj >= 0, obj, ids.n_objects)
    return jnp.zeros(ids.n_objects, bool).at[obj].set(True, mode="drop")


def cup_touches_anything(ids: SceneIds, state: physics.PhysicsState,
                         tolerance: float = TOUCH_TOLERANCE) -> jax.Array:
    """True if the cup touches any geom (objects, static objects, table): scalar bool."""
    pairs, dist = physics.contacts(state)
    involves = (pairs[:, 0] == ids.cup_geom) | (pairs[:, 1] == ids.cup_geom)
    return jnp.any(involves & (dist <= tolerance))


def object_touches_other(ids: SceneIds, state: physics.PhysicsState, obj: jax.Array,
                         tolerance: float = TOUCH_TOLERANCE) -> jax.Array:
    """True if object ``obj`` touches anything but itself and the cup (scalar bool).

    ``obj`` may be -1 (nothing held): then False.
    """
    pairs, dist = physics.contacts(state)
    geom_object = jnp.asarray(ids.geom_object)
    o1, o2 = geom_object[pairs[:, 0]], geom_object[pairs[:, 1]]
    cup = (pairs[:, 0] == ids.cup_geom) | (pairs[:, 1] == ids.cup_geom)
    mine = ((o1 == obj) ^ (o2 == obj)) & ~cup
    return (obj >= 0) & jnp.any(mine & (dist <= tolerance))


def held_object(ids: SceneIds, state: physics.PhysicsState) -> jax.Array:
    """Index of the held object, -1 if none: scalar int32."""
    if not np.any(ids.weld >= 0):
        return jnp.int32(-1)
    graspable = np.nonzero(ids.weld >= 0)[0]
    active = state.data.eq_active[ids.weld[graspable]]
    return jnp.where(jnp.any(active), jnp.asarray(graspable)[jnp.argmax(active)], -1).astype(jnp.int32)


def activate(ids: SceneIds, state: physics.PhysicsState, obj: jax.Array, on: jax.Array) -> physics.PhysicsState:
    """Switch on object ``obj``'s weld at the current relative pose where ``on`` (scalar bool).

    Static objects (no weld) and ``obj = -1`` activate nothing.
    """
    weld = jnp.asarray(ids.weld)[jnp.maximum(obj, 0)]
    on = on & (obj >= 0) & (weld >= 0)
    d = state.data
    body = jnp.asarray(ids.body)[jnp.maximum(obj, 0)]
    p1, q1 = d.xpos[ids.cup_body], d.xquat[ids.cup_body]
    p2, q2 = d.xpos[body], d.xquat[body]
    r1 = d.xmat[ids.cup_body]
    relpos = r1.T @ (p2 - p1)
    relquat = quat_mul(_quat_conj(q1), q2)
    relquat = relquat / jnp.linalg.norm(relquat)
    row = state.eq_data[jnp.maximum(weld, 0)]
    row = row.at[0:3].set(0.0).at[3:6].set(relpos).at[6:10].set(relquat)
    w = jnp.maximum(weld, 0)
    eq_data = jnp.where(on, state.eq_data.at[w].set(row), state.eq_data)
    eq_active = jnp.where(on, d.eq_active.at[w].set(True), d.eq_active)
    return state.replace(data=d.replace(eq_active=eq_active), eq_data=eq_data)


def release(state: physics.PhysicsState) -> physics.PhysicsState:
    """Switch every weld off."""
    d = state.data
    return state.replace(data=d.replace(eq_active=jnp.zeros_like(d.eq_active)))
