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
"Why Pick&Place-only gains from more grey cubes"). This is ``layout="column"``, the default, which
every cluttered result so far used.

``layout="pile"`` (``pile_slots``; ours, from session 12's prototype) builds the pile in place
instead: the cubes of one target fill slots in the target's frame in this order: a *cover* cube
on the target's top (for a share ``cover_prob`` of the targets), the 8 *ring* cells around it on
the table at ``pile_pitch``, a *top* layer of 4 cubes at (+-pitch/2, +-pitch/2) one layer up,
resting on the target (or its cover) and the ring, then the 16 *outer* cells of the 5 x 5 grid on
the table; the order within a kind is random. A slot is skipped where its cube would start
inside another object or an earlier cube, or outside the workspace; a cube left without a slot
falls back to the column rule. Cubes start ``pile_gap`` above their support, so the pile settles
in place, and the clutter grows with ``n_additional``: more cubes beside the target and, once a
target's cover and ring are taken (its 9th or 10th cube), a top layer over its centre.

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
LAYOUTS = ("column", "pile")
PILE_YAW_JITTER = math.radians(4.0)  # ring/top/outer cubes: the target's yaw +- this (ours)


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
      layout: "column" (cubes dropped in a column over each target, the default; it topples, so
        the clutter does not grow with the count) or "pile" (built in place around and on each
        target; see the module docstring). Ours: the paper only says "dropped from above".
      cover_prob: pile only: probability (0..1) that a target gets a cube on its top (ours: 0.5,
        so that about half the targets start with a clear pick at low counts; at 1.0 almost no
        pick is clear: session 12's prototype).
      pile_pitch: pile only: spacing (m) of the pile's cells, at least a cube side plus 5 mm
        (ours: 4.7 cm, 7 mm between 4 cm cubes).
      pile_gap: pile only: height (m, > 0) of each cube's bottom above its support at the start
        (ours: 3 mm, so that nothing starts interpenetrating and nothing falls far).
      pile_jitter: pile only: uniform xy noise (m, +-, at most 2 mm so neighbouring cells never
        start inside each other) of ring, top and outer cubes (ours: 2 mm); their yaw is the
        target's +- ``PILE_YAW_JITTER``, the cover cube's uniform.
      cover_offset: pile only: uniform xy offset (m, +-, at most a cube's half side) of the
        cover cube from the target's centre (ours: 1.2 cm, so that a 4 cm block supports it).
    """

    n_additional: int = 6
    drop_height: float = 0.04
    spacing: float = 0.045
    spread: float = 0.015
    settle_steps: int = 150
    layout: str = "column"
    cover_prob: float = 0.5
    pile_pitch: float = 0.047
    pile_gap: float = 0.003
    pile_jitter: float = 0.002
    cover_offset: float = 0.012

    def __post_init__(self):
        check.integer(self, "n_additional", *N_ADDITIONAL_RANGE, note="paper")
        check.at_least(self, "spacing", 2 * CUBE_HALF, unit="m", note="a cube")
        check.at_least(self, "drop_height", CUBE_HALF, unit="m")
        check.at_least(self, "spread", 0, unit="m")
        check.at_least(self, "settle_steps", 1)
        check.one_of(self, "layout", LAYOUTS)
        check.in_range(self, "cover_prob", 0.0, 1.0)
        check.above(self, "pile_gap", 0, unit="m")
        check.in_range(self, "pile_jitter", 0.0, 0.002, unit="m")
        reach = 2 * CUBE_HALF * (math.cos(PILE_YAW_JITTER) + math.sin(PILE_YAW_JITTER))
        check.require(self, "pile_pitch", self.pile_pitch - 2 * self.pile_jitter >= reach,
                      f">= {reach + 2 * self.pile_jitter:.4f} m (two cubes turned by up to "
                      f"{math.degrees(PILE_YAW_JITTER):.0f} degrees, {self.pile_jitter} m of "
                      "jitter each, must not start inside each other)")
        check.in_range(self, "cover_offset", 0.0, CUBE_HALF, unit="m")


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
    """Place the clutter cubes above / around the targets (``config.layout``; module docstring).

    Args:
      key: PRNG key.
      scene: the scene (static).
      lay: the layout with the targets already placed; targets outside the workspace (parked)
        get no cubes. If no target is in the workspace the cubes stay where ``lay`` has them.
      targets: [T] object indices of the target objects (static).
      clutter: [K] object indices of the cubes (static).
      config: the clutter settings.
    Returns:
      ``lay`` with the K cubes' poses set (flat).
    """
    targets = np.asarray(targets, np.int32)
    clutter = np.asarray(clutter, np.int32)
    k = len(clutter)
    if k == 0 or len(targets) == 0:
        return lay
    k_xy, k_yaw = jax.random.split(key)  # the column layout's draws, as before the pile existed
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
    yaw = jax.random.uniform(k_yaw, (k,), minval=-jnp.pi, maxval=jnp.pi)
    if config.layout == "pile":
        xy, z, yaw = _pile(jax.random.fold_in(key, 1), scene, lay, targets, clutter, which, xy,
                           base_z, yaw, config)
    else:
        z = _column_heights(xy, base_z, config.spacing)
    pos = jnp.concatenate([xy, z[:, None]], axis=1)
    quat = L.yaw_quat(yaw)
    pos = jnp.where(n_act > 0, pos, lay.pos[clutter])
    quat = jnp.where(n_act > 0, quat, lay.quat[clutter])
    return L.Layout(pos=lay.pos.at[clutter].set(pos), quat=lay.quat.at[clutter].set(quat))


def _column_height(xy_i, base_z_i, prev_xy, prev_z, spacing: float):
    """Start height of a cube at ``xy_i``: ``base_z_i``, or ``spacing`` above the highest earlier
    cube (``prev_xy`` [M, 2], ``prev_z`` [M]) whose footprint could overlap its own."""
    if prev_z is None:
        return base_z_i
    near = jnp.linalg.norm(prev_xy - xy_i, axis=-1) < _CUBE_OVERLAP_XY
    return jnp.maximum(base_z_i, jnp.max(jnp.where(near, prev_z + spacing, -jnp.inf)))


def _column_heights(xy, base_z, spacing: float):
    """[K] start heights of the column layout (cubes in order, K <= 16: a static loop)."""
    z = []
    for i in range(xy.shape[0]):
        prev = (xy[:i], jnp.stack(z)) if i else (None, None)
        z.append(_column_height(xy[i], base_z[i], *prev, spacing))
    return jnp.stack(z)


# -- the pile layout ------------------------------------------------------------------------------

COVER, RING, TOP, OUTER = 0, 1, 2, 3  # slot kinds of the pile, filled in this order


def pile_slots() -> tuple[np.ndarray, np.ndarray]:
    """The pile's slots around one target: cells [S, 2] (in units of the first ring's offset
    along the target's x and y axes) and kinds [S] (COVER, RING, TOP, OUTER); S = 29."""
    ring = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]
    top = [(-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)]
    outer = [(i, j) for i in range(-2, 3) for j in range(-2, 3) if max(abs(i), abs(j)) == 2]
    cells = [(0.0, 0.0)] + ring + top + outer
    kinds = [COVER] + [RING] * len(ring) + [TOP] * len(top) + [OUTER] * len(outer)
    return np.array(cells, np.float32), np.array(kinds, np.int32)


def object_footprints(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per object of the pool, from its template's geoms (boxes; per-episode resizing is not
    seen): half extents [N, 2] of its footprint in its own frame, the radius [N] of a disc
    around its origin that holds the footprint, and the height [N] of its top above its origin."""
    m = scene.mj_model
    half, radius, top = [], [], []
    for geoms in scene.ids.object_geoms:
        pos, size = m.geom_pos[geoms], m.geom_size[geoms]
        half.append(np.max(np.abs(pos[:, :2]) + size[:, :2], axis=0))
        radius.append(np.max(np.linalg.norm(pos[:, :2], axis=-1)
                             + np.linalg.norm(size[:, :2], axis=-1)))
        top.append(np.max(pos[:, 2] + size[:, 2]))
    return (np.array(half, np.float32), np.array(radius, np.float32),
            np.array(top, np.float32))


def _pile(key, scene: Scene, lay: L.Layout, targets, clutter, which, fallback_xy, base_z, yaw,
          config: ClutterConfig):
    """xy [K, 2], z [K] and yaw [K] of the pile layout (see the module docstring).

    Each target's slots (``pile_slots``) are laid out in its frame: ring cell (i, j) sits at
    (i (hx + H + g), j (hy + H + g)) from its centre, hx, hy the target's template half extents,
    H the cube's half side, g = ``pile_pitch`` - 2 H; outer cells one ``pile_pitch`` further out.
    A cube takes the first free slot of its target in fill order; a slot is not free if the cube
    could start inside an earlier cube of the same layer, inside an object other than its own
    target, or beyond the workspace. ``fallback_xy`` [K, 2] / ``base_z`` [K] / ``yaw`` [K]: the
    column layout's, for cubes left without a slot."""
    h, g = CUBE_HALF, config.pile_gap
    cells, kinds = pile_slots()
    n_slots, n_t, k = len(kinds), len(targets), len(clutter)
    k_order, k_cover, k_off, k_jit, k_jyaw = jax.random.split(key, 5)
    half, radius, top = object_footprints(scene)
    tpos = lay.pos[targets]
    tyaw = yaw_of_quat(lay.quat[targets])
    t_top = tpos[:, 2] + jnp.asarray(top[targets])  # [T] height of each target's top
    # Slot offsets in the target's frame [T, S, 2]: |c| <= 1 scales the ring's offset, each
    # unit beyond adds a pitch.
    step = jnp.asarray(half[targets] + h + (config.pile_pitch - 2 * h))[:, None]  # [T, 1, 2]
    c = jnp.asarray(cells)[None]
    off = jnp.sign(c) * (jnp.minimum(jnp.abs(c), 1.0) * step
                         + jnp.maximum(jnp.abs(c) - 1.0, 0.0) * config.pile_pitch)
    cover_off = jax.random.uniform(k_off, (n_t, 2), minval=-config.cover_offset,
                                   maxval=config.cover_offset)
    off = off.at[:, 0].set(cover_off)
    slot_xy = tpos[:, None, :2] + jnp.einsum("tij,tsj->tsi", rot2(tyaw), off)  # [T, S, 2]
    has_cover = jax.random.uniform(k_cover, (n_t,)) < config.cover_prob  # [T]
    kinds_j = jnp.asarray(kinds)
    # Layers, each cube's bottom a gap above whatever it may rest on: the table (ring, outer),
    # the target and the ring's tops (cover), the cover or the target and the ring (top).
    table_z = h + g
    first = jnp.maximum(t_top, 2 * h + g)  # [T] the target's top or the ring's, the higher
    cover_z = first + g + h
    top_z = jnp.where(has_cover, cover_z + h, first) + g + h
    slot_z = jnp.where(kinds_j[None] == COVER, cover_z[:, None],
                       jnp.where(kinds_j[None] == TOP, top_z[:, None], table_z))
    # Fill order per target: kind first, random within a kind; an unused cover starts taken.
    rank = kinds_j[None] * 10.0 + jax.random.uniform(k_order, (n_t, n_slots))
    fill = jnp.argsort(rank, axis=1)  # [T, S] slot indices in fill order
    used = jnp.zeros((n_t, n_slots), bool).at[:, 0].set(~has_cover)
    # Objects other than the cubes, where they are in the workspace: [O].
    others = np.setdiff1d(np.arange(lay.pos.shape[0]), clutter)
    opos = lay.pos[others]
    o_in = ws.xy_in_workspace(opos[:, 0], opos[:, 1])
    o_reach = jnp.asarray(radius[others]) + math.sqrt(2.0) * h + config.pile_jitter * 2
    o_top = opos[:, 2] + jnp.asarray(top[others])
    lo = jnp.array([ws.X_BOUNDS[0], ws.Y_BOUNDS[0]]) + 2 * h
    hi = jnp.array([ws.X_BOUNDS[1], ws.Y_BOUNDS[1]]) - 2 * h
    jit_xy = jax.random.uniform(k_jit, (k, 2), minval=-config.pile_jitter, maxval=config.pile_jitter)
    jit_yaw = jax.random.uniform(k_jyaw, (k,), minval=-PILE_YAW_JITTER, maxval=PILE_YAW_JITTER)
    cube_reach = 2.0 * h * (math.cos(PILE_YAW_JITTER) + math.sin(PILE_YAW_JITTER))
    xs, zs, yaws, slotted = [], [], [], []
    for i in range(k):  # K <= 16: a static loop
        t = which[i]
        idx = fill[t]  # [S]
        cand_xy = slot_xy[t][idx] + jit_xy[i]
        cand_z = slot_z[t][idx]
        ok = ~used[t][idx] & jnp.all((cand_xy >= lo) & (cand_xy <= hi), axis=-1)
        own = jnp.asarray(others)[None, :] == jnp.asarray(targets)[t]
        d_o = jnp.linalg.norm(cand_xy[:, None] - opos[None, :, :2], axis=-1)  # [S, O]
        below_top = (cand_z[:, None] - h) < o_top[None]
        ok &= ~jnp.any((d_o < o_reach[None]) & below_top & o_in[None] & ~own, axis=1)
        prev = (jnp.stack(xs), jnp.stack(zs)) if i else (None, None)  # earlier cubes [i, 2], [i]
        if i:
            pxy, pz = prev
            d_c = jnp.linalg.norm(cand_xy[:, None] - pxy[None], axis=-1)  # [S, i]
            aligned = ((which[:i] == t) & jnp.stack(slotted))[None]
            # One pile's slotted cubes are turned alike (yaw within +- the jitter): they may come
            # as close as cube_reach; cubes of other piles or fallbacks may be turned any way.
            lim = jnp.where(aligned, cube_reach, _CUBE_OVERLAP_XY)
            ok &= ~jnp.any((d_c < lim) & (jnp.abs(cand_z[:, None] - pz[None]) < 2 * h), axis=1)
        has = jnp.any(ok)
        j = jnp.argmax(ok)
        z_fb = _column_height(fallback_xy[i], base_z[i], *prev, config.spacing)
        xs.append(jnp.where(has, cand_xy[j], fallback_xy[i]))
        zs.append(jnp.where(has, cand_z[j], z_fb))
        yaws.append(jnp.where(has & (kinds_j[idx[j]] != COVER), tyaw[t] + jit_yaw[i], yaw[i]))
        slotted.append(has)
        used = used.at[t, idx[j]].set(used[t, idx[j]] | has)
    return jnp.stack(xs), jnp.stack(zs), jnp.stack(yaws)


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
