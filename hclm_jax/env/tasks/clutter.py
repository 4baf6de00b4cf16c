"""Clutter of the cluttered tasks, and helpers every task module shares (DESIGN section 6).

Clutter: ``n_additional`` grey 4 cm cubes (paper: 6 by default, up to 16; colour (186, 176, 172))
are appended to a task's pool (``clutter_pool``), dropped from above the task's target objects
(``drop_clutter``) and left to settle during reset (``ClutterConfig.settle_steps`` becomes the
task's ``reset_settle_steps``), so that they cover and occlude the targets. ``grey_fields``
colours them.

How the drop is arranged (ours; the paper only says "dropped from above the targets"): cube i is
assigned round-robin to the targets that are in the workspace (parked targets get none) and
placed at the target's xy plus Gaussian noise (std ``spread``, clipped to 2 std). Its centre
starts ``drop_height`` above the target's top, or ``spacing`` above the highest earlier cube
whose footprint could overlap its own (xy distance < 4 sqrt(2) cm), whichever is higher. So
cubes never start interpenetrating, and cubes over one target start as a column. Measured
(session 12, cluttered-place-red-in-green, 50 test seeds): a tall column topples rather than
landing as a stack; its upper cubes fall far, scatter and knock cubes off the target, so more
cubes leave the target LESS covered (red block visible 55 % with 6 cubes, 83 % with 16; the
oracle's pick clear in 44 % and 86 % of scenes; 0.4 and 3.3 cubes thrown out of the
workspace). The clutter therefore does not grow with ``n_additional`` (docs/results.md,
"Why Pick&Place-only gains from more grey cubes").

Shared helpers (used by the task modules of both developers): layout writing
(``place_objects``), angle differences with a symmetry, the oracle's pick pixel (Ravens: the
visible pixel farthest from the mask border) with the object's visible pixel count and whether
the cup's way is clear (``pick_pixels``), and its place pixel for a target pose
(``place_action``).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import config_checks as check
from hclm_jax import workspace as ws
from hclm_jax.env import layout as L
from hclm_jax.env.scene import Scene

GREY_RGBA = (186 / 255, 176 / 255, 172 / 255, 1.0)
CUBE_HALF = 0.02  # half size (m) of a clutter cube (template "block")
_CUBE_OVERLAP_XY = 2.0 * math.sqrt(2.0) * CUBE_HALF + 1e-3  # footprints of any yaw may overlap below this
N_ADDITIONAL_RANGE = (6, 16)  # paper: 6 in training, up to 16 in the generalisation study


@dataclasses.dataclass(frozen=True)
class ClutterConfig:
    """Grey cubes dropped on the targets of a cluttered task.

    Attributes:
      n_additional: number of grey 4 cm cubes, 6..16 (paper: 6 by default; 6-16 in its
        generalisation study).
      drop_height: height (m) of the lowest dropped cube's centre above the top of its target
        (ours). A target's top is taken as twice its body origin's height, which holds for every
        free template resting on the table (block, l_block, box: origin at mid-height). 0.04
        leaves 2 cm between the cube's bottom and the target's top.
      spacing: vertical spacing (m) between the centres of cubes whose footprints may overlap
        (ours; 4 cm cube + 5 mm gap).
      spread: xy standard deviation (m) of the drop positions around the target (ours; clipped
        to 2 std). Small, so that most cubes land on or next to the target.
      settle_steps: cap on control steps (10 ms each at the default physics settings) of settling
        after the drop; settling stops early once everything rests (ours: 1.5 s of a column of 16).
    """

    n_additional: int = 6
    drop_height: float = 0.04
    spacing: float = 0.045
    spread: float = 0.015
    settle_steps: int = 150

    def __post_init__(self):
        check.integer(self, "n_additional", *N_ADDITIONAL_RANGE, note="paper")
        check.at_least(self, "spacing", 2 * CUBE_HALF, unit="m", note="a cube")
        check.at_least(self, "drop_height", CUBE_HALF, unit="m")
        check.at_least(self, "spread", 0, unit="m")
        check.at_least(self, "settle_steps", 1)


def clutter_pool(config: ClutterConfig) -> tuple[tuple[str, int], ...]:
    """Pool entries to append (last) to a task's pool: ``(("block", n_additional),)``."""
    return (("block", int(config.n_additional)),)


def clutter_objects(base_pool, config: ClutterConfig) -> np.ndarray:
    """Object indices of the clutter cubes when ``clutter_pool(config)`` follows ``base_pool``."""
    start = pool_size(base_pool)
    return np.arange(start, start + int(config.n_additional), dtype=np.int32)


def pool_size(pool) -> int:
    """Number of objects of a pool."""
    return int(sum(int(c) for _, c in pool))


def pool_ranges(pool) -> tuple[np.ndarray, ...]:
    """Object indices of each pool entry, in order: one int32 array per (template, count)."""
    out, start = [], 0
    for _, count in pool:
        out.append(np.arange(start, start + int(count), dtype=np.int32))
        start += int(count)
    return tuple(out)


def drop_clutter(key: jax.Array, scene: Scene, lay: L.Layout, targets: np.ndarray,
                 clutter: np.ndarray, config: ClutterConfig) -> L.Layout:
    """Place the clutter cubes above the targets (see the module docstring).

    Args:
      key: PRNG key.
      scene: the scene (static).
      lay: the layout with the targets already placed; targets outside the workspace (parked)
        get no cubes. If no target is in the workspace the cubes stay where ``lay`` has them.
      targets: [T] object indices of the target objects (static).
      clutter: [K] object indices of the cubes (static).
      config: the clutter settings.
    Returns:
      ``lay`` with the K cubes' poses set (random yaw, flat).
    """
    del scene
    targets = np.asarray(targets, np.int32)
    clutter = np.asarray(clutter, np.int32)
    k = len(clutter)
    if k == 0 or len(targets) == 0:
        return lay
    k_xy, k_yaw = jax.random.split(key)
    tpos = lay.pos[targets]  # [T, 3]
    active = ws.xy_in_workspace(tpos[:, 0], tpos[:, 1])
    n_act = jnp.sum(active)
    order = jnp.nonzero(active, size=len(targets), fill_value=0)[0]
    which = order[jnp.arange(k) % jnp.maximum(n_act, 1)]  # [K] target of each cube
    noise = jnp.clip(jax.random.normal(k_xy, (k, 2)), -2.0, 2.0) * config.spread
    lo = jnp.array([ws.X_BOUNDS[0], ws.Y_BOUNDS[0]]) + 2 * CUBE_HALF
    hi = jnp.array([ws.X_BOUNDS[1], ws.Y_BOUNDS[1]]) - 2 * CUBE_HALF
    xy = jnp.clip(tpos[which, :2] + noise, lo, hi)
    base_z = 2.0 * tpos[which, 2] + config.drop_height
    z = []
    for i in range(k):  # K <= 16: a static loop
        zi = base_z[i]
        if i:
            prev = jnp.stack(z)
            near = jnp.linalg.norm(xy[:i] - xy[i], axis=-1) < _CUBE_OVERLAP_XY
            zi = jnp.maximum(zi, jnp.max(jnp.where(near, prev + config.spacing, -jnp.inf)))
        z.append(zi)
    pos = jnp.concatenate([xy, jnp.stack(z)[:, None]], axis=1)
    yaw = jax.random.uniform(k_yaw, (k,), minval=-jnp.pi, maxval=jnp.pi)
    quat = L.yaw_quat(yaw)
    pos = jnp.where(n_act > 0, pos, lay.pos[clutter])
    quat = jnp.where(n_act > 0, quat, lay.quat[clutter])
    return L.Layout(pos=lay.pos.at[clutter].set(pos), quat=lay.quat.at[clutter].set(quat))


def object_geoms(scene: Scene, objects) -> np.ndarray:
    """Geom ids of the given objects, concatenated (int32)."""
    objects = np.asarray(objects, np.int32).reshape(-1)
    if objects.size == 0:
        return np.zeros(0, np.int32)
    return np.concatenate([scene.ids.object_geoms[o] for o in objects]).astype(np.int32)


def set_rgba(scene: Scene, fields, objects, rgba):
    """``fields`` with every geom of ``objects`` coloured ``rgba`` ([4], or [len(objects), 4])."""
    objects = np.asarray(objects, np.int32).reshape(-1)
    if objects.size == 0:
        return fields
    rgba = jnp.broadcast_to(jnp.asarray(rgba, jnp.float32), (objects.size, 4))
    counts = np.array([len(scene.ids.object_geoms[o]) for o in objects])
    per_geom = jnp.repeat(rgba, counts, axis=0, total_repeat_length=int(counts.sum()))
    return fields.replace(geom_rgba=fields.geom_rgba.at[object_geoms(scene, objects)].set(per_geom))


def grey_fields(scene: Scene, fields, clutter: np.ndarray):
    """``ModelFields`` with the clutter cubes' geoms coloured ``GREY_RGBA``."""
    return set_rgba(scene, fields, clutter, GREY_RGBA)


# -- layout helpers -----------------------------------------------------------------------------

def place_objects(lay: L.Layout, objects, xy, z, yaw, ok) -> L.Layout:
    """Write poses of ``objects`` [M] (xy [M, 2], z [M], yaw [M]) where ``ok`` [M]; others keep theirs."""
    objects = np.asarray(objects, np.int32)
    pos = jnp.concatenate([xy, jnp.broadcast_to(jnp.asarray(z, jnp.float32), ok.shape)[:, None]], 1)
    pos = jnp.where(ok[:, None], pos, lay.pos[objects])
    quat = jnp.where(ok[:, None], L.yaw_quat(yaw), lay.quat[objects])
    return L.Layout(pos=lay.pos.at[objects].set(pos), quat=lay.quat.at[objects].set(quat))


def half_box(margin: float, static: bool):
    """(low, high) [2] corners for centres in the left (static, y > 0) or right (targets, y < 0)
    half of the workspace, ``margin`` (m) from the workspace edges and from the y = 0 line."""
    x0, x1 = ws.X_BOUNDS
    y0, y1 = ws.Y_BOUNDS
    if static:
        return jnp.array([x0 + margin, margin]), jnp.array([x1 - margin, y1 - margin])
    return jnp.array([x0 + margin, y0 + margin]), jnp.array([x1 - margin, -margin])


def rest_z(scene: Scene, objects) -> jnp.ndarray:
    """Height of each object's origin resting flat on the table at its template size: [M]."""
    return jnp.asarray(scene.ids.park_pos[np.asarray(objects, np.int32), 2], jnp.float32)


# -- pose helpers -------------------------------------------------------------------------------

def yaw_of_quat(q):
    """Yaw (rad) of quaternions [..., 4] (w, x, y, z) of mostly-upright bodies."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def angle_diff(a, b, symmetry: float = 2.0 * math.pi):
    """|a - b| modulo ``symmetry`` (rad), in [0, symmetry / 2]; symmetry 0 means none (2 pi)."""
    period = 2.0 * math.pi if symmetry <= 0 else symmetry
    d = jnp.mod(jnp.asarray(a) - jnp.asarray(b) + period / 2.0, period) - period / 2.0
    return jnp.abs(d)


def object_xy_yaw(scene: Scene, pstate, objects):
    """World xy [M, 2], yaw [M] and z [M] of objects from ``xpos``/``xquat``."""
    b = scene.ids.body[np.asarray(objects, np.int32)]
    d = pstate.data
    return d.xpos[b, :2], yaw_of_quat(d.xquat[b]), d.xpos[b, 2]


def in_workspace(xy):
    """[M] bool: xy [M, 2] inside the workspace bounds."""
    return ws.xy_in_workspace(xy[..., 0], xy[..., 1])


def rot2(theta):
    """2-D rotation matrices [..., 2, 2]."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


# -- oracle helpers -----------------------------------------------------------------------------

def pick_pixel(segmentation, obj, max_depth: int = 24):
    """Ravens' oracle pick pixel: the visible pixel of ``obj`` farthest from its mask's border.

    The depth of a pixel is the number of 3x3 erosions it survives (chessboard distance to the
    border, capped at ``max_depth``); ties go to the deepest pixel nearest the deepest pixels'
    centroid, so the cup lands well inside the object's visible top, not on clutter next to it.

    Args:
      segmentation: [H, W] int32 object index per pixel.
      obj: scalar int, the object index.
    Returns:
      (pixel int32 [2] (row u, column v), visible pixel count int32 []).
    """
    mask = segmentation == obj

    def body(carry, _):
        # depth counts the erosions a pixel has survived so far
        m, depth = carry
        depth = depth + m.astype(jnp.int32)
        e = jax.lax.reduce_window(m.astype(jnp.int32), 1, jax.lax.min, (3, 3), (1, 1), "SAME")
        return (e.astype(bool) & m, depth), None

    (_, depth), _ = jax.lax.scan(body, (mask, jnp.zeros(mask.shape, jnp.int32)), None, length=max_depth)
    best = depth == jnp.max(depth)
    best = best & mask
    rows = jnp.arange(mask.shape[0], dtype=jnp.float32)[:, None]
    cols = jnp.arange(mask.shape[1], dtype=jnp.float32)[None, :]
    n = jnp.maximum(jnp.sum(best), 1)
    cu = jnp.sum(jnp.where(best, rows, 0.0)) / n
    cv = jnp.sum(jnp.where(best, cols, 0.0)) / n
    dist = jnp.where(best, (rows - cu) ** 2 + (cols - cv) ** 2, jnp.inf)
    flat = jnp.argmin(dist.reshape(-1))
    pix = jnp.stack([flat // mask.shape[1], flat % mask.shape[1]]).astype(jnp.int32)
    return pix, jnp.sum(mask).astype(jnp.int32)


# Half side (px) of the square around a pick pixel that the cup may touch (ours): 3 px = 9.4 mm
# between pixel centres, more than the half side (7.5 mm) of the 1.5 cm square cup, which the pick
# always lowers at yaw 0 (axis-aligned with the pixel grid).
CUP_CLEAR_HALF_PX = 3
# Another object counts as in the cup's way when its top inside that square is above the pick
# pixel's height minus this (m): higher, level or nearly level with the target's top (ours).
CUP_CLEAR_MARGIN = 0.005


def pick_is_clear(segmentation, height, obj, pix, half: int = CUP_CLEAR_HALF_PX,
                  margin: float = CUP_CLEAR_MARGIN) -> jax.Array:
    """True if the cup, lowered at ``pix``, touches ``obj`` before anything else: no pixel of
    another object within ``half`` px (chessboard) of ``pix`` is higher than the height at ``pix``
    minus ``margin``. Without this check an oracle aiming at a target's visible sliver next to
    a clutter cube lying on it lifts the cube instead (ours; Ravens' clean scenes never need it).

    Args:
      segmentation: [H, W] int32 object index per pixel (-1: table).
      height: [H, W] float heights (m).
      obj: scalar int, the object to pick; pix: int32 [2] (row, column).
    Returns:
      bool [].
    """
    win = 2 * half + 1
    seg = jax.lax.dynamic_slice(jnp.pad(segmentation, half, constant_values=-1), pix, (win, win))
    hgt = jax.lax.dynamic_slice(jnp.pad(height.astype(jnp.float32), half), pix, (win, win))
    top = height[pix[0], pix[1]].astype(jnp.float32)
    return ~jnp.any((seg != obj) & (seg >= 0) & (hgt > top - margin))


def prefer_clear(candidates, clear) -> jax.Array:
    """The candidates with a clear pick (``pick_is_clear``) if there is any, else all of them:
    bool [M]. An oracle then never aims past a clutter cube while another target is free to
    pick, and still acts (as Ravens' would) on a visible one when none is."""
    ok = candidates & clear
    return jnp.where(jnp.any(ok), ok, candidates)


def pick_pixels(segmentation, height, objects):
    """``pick_pixel`` and ``pick_is_clear`` of several objects at once.

    Args:
      segmentation: [H, W] int32; height: [H, W] float; objects: [M] object indices.
    Returns:
      (pixels int32 [M, 2], visible pixel counts int32 [M], clear bool [M]).
    """
    objects = jnp.asarray(np.asarray(objects, np.int32))
    pix, n_vis = jax.vmap(lambda o: pick_pixel(segmentation, o))(objects)
    clear = jax.vmap(lambda o, p: pick_is_clear(segmentation, height, o, p))(objects, pix)
    return pix, n_vis, clear


def place_action(pick_pix, obj_xy, obj_yaw, target_xy, target_yaw, symmetry: float = 2.0 * math.pi):
    """Place pixel and rotation bin that bring an object, held at ``pick_pix``, onto a target.

    The cup holds the object with the pick offset d = object origin - pick point; during the
    place the held object turns by theta = ``bin_to_angle(rot, 36)`` about the cup axis
    (counter-clockwise from above = +yaw), so it lands with its origin at p1 + R(theta) d and yaw
    yaw + theta. Solving for the target: theta = target_yaw - yaw (the smallest turn modulo the
    object's ``symmetry``), quantised to a bin, and p1 = target_xy - R(theta_q) d.

    Args:
      pick_pix: int32 [2] pick pixel (u, v).
      obj_xy: [2] current object origin; obj_yaw: [] current yaw.
      target_xy: [2]; target_yaw: [].
      symmetry: the object's yaw symmetry (rad); 0 or 2 pi means none.
    Returns:
      (place pixel int32 [2] (u, v), rotation bin int32 [], place pixel inside the image: bool []).
    """
    period = 2.0 * math.pi if symmetry <= 0 else symmetry
    theta = jnp.mod(target_yaw - obj_yaw + period / 2.0, period) - period / 2.0
    rot = ws.angle_to_bin(theta, ws.PLACE_ROTATIONS)
    theta_q = ws.bin_to_angle(rot, ws.PLACE_ROTATIONS)
    px, py = ws.pixel_to_xy(pick_pix[0].astype(jnp.float32), pick_pix[1].astype(jnp.float32))
    d = obj_xy - jnp.stack([px, py])
    p1 = target_xy - rot2(theta_q) @ d
    u, v = ws.xy_to_pixel(p1[0], p1[1])
    ok = ws.pixel_in_image(u, v)
    u = jnp.clip(u, 0, ws.HEIGHT - 1)
    v = jnp.clip(v, 0, ws.WIDTH - 1)
    return jnp.stack([u, v]).astype(jnp.int32), rot.astype(jnp.int32), ok
