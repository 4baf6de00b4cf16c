"""Orthographic top-down RGB-D heightmap of box geoms, in pure JAX (DESIGN section 2).

One downward ray per pixel centre of the workspace heightmap (layout, bounds and pixel size from
``hclm_jax.workspace``: row u <-> y, column v <-> x). Every rendered geom is a box (objects are
boxes or unions of boxes), so the fast path is an exact vertical-ray / oriented-box slab test,
evaluated only in a square pixel window around each box's projected centre:

1. At construction (host, once per scene) ``make_render_spec`` sorts the drawn geoms into
   buckets by window size, from a caller-given bound on each geom's half extents (box sizes
   change per episode, so the bound is the largest size the geom can take). The window of a
   bucket is the smallest of ``window_sizes`` whose half width, less one pixel, covers the
   geom's largest possible footprint radius ``|half extents|`` (any orientation).
2. ``render`` evaluates, per bucket (vmapped over its geoms), the top intersection height of the
   downward ray through each window pixel with the box.
3. The windows are merged exactly, with block scatters (one index per window) into a canvas
   padded by the largest window: a scatter-max of the float heights, then a scatter-max of the
   geom index over the window pixels whose height equals that maximum (no quantisation; on an
   exact tie the larger geom index wins). The padding is cut off, so window pixels outside the
   image, and parked geoms (far outside the workspace), draw nothing.

Where no box is hit (the table or mat) the height is 0, the segmentation -1 and the colour the
mat colour of the spec. The table top is z = 0 by convention (DESIGN section 2); group-0 geoms
(table, mat) are never drawn, and boxes below the table are not drawn. Boxes at any height are
drawn (there is no ray start height), and heights are clipped to the workspace z bounds, so an
object held above 0.28 m shows at 0.28 m.

``render_with_mjx_ray`` is the reference: ``mujoco.mjx.ray`` through every pixel centre, with
the same output record. It needs a model with at least one material (DESIGN section 2).
"""
from __future__ import annotations

from typing import Sequence

import chex
import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax
from mujoco import mjx

from hclm_jax import workspace as ws

DEFAULT_MAT_RGB = (50, 50, 50)
DEFAULT_WINDOW_SIZES = (16, 32, 64, 128, 256, 512)
RENDERED_GROUPS = (1, 2)  # objects and visual-only markers; 0 is table/mat, 3 the robot

# |r_i| is floored here so that a horizontal box axis (r_i = 0, e.g. every upright box) needs no
# branch: its slab bounds become about +-1e28, i.e. "no constraint on z" inside the slab and
# "no hit" outside it. Small enough that only a ray exactly on a vertical face is ambiguous.
_AXIS_EPS = 1e-30

# A [n, W, W] block of updates (or slices) at n corners [n, 2] of a 2-D canvas.
_WINDOW_SCATTER = lax.ScatterDimensionNumbers(
    update_window_dims=(1, 2), inserted_window_dims=(), scatter_dims_to_operand_dims=(0, 1)
)
_WINDOW_GATHER = lax.GatherDimensionNumbers(
    offset_dims=(1, 2), collapsed_slice_dims=(), start_index_map=(0, 1)
)
_IN_BOUNDS = lax.GatherScatterMode.PROMISE_IN_BOUNDS  # ``_window_pixels`` keeps windows in the canvas


@flax.struct.dataclass
class Heightmap:
    """Observation of one env (add a leading batch axis [B, ...] under vmap).

    Attributes:
      rgb: uint8 [320, 160, 3] colour.
      height: float32 [320, 160] metres above the table, clipped to ``workspace.Z_BOUNDS``.
      segmentation: int32 [320, 160] object index (``geom_segid`` of the visible geom), -1 for
        the table/background.
    """

    rgb: jax.Array
    height: jax.Array
    segmentation: jax.Array


@flax.struct.dataclass
class RenderSpec:
    """Static description of what ``render`` draws; a pytree without leaves (jit/vmap-safe).

    Built on the host by ``make_render_spec``; hashable, so it can also be a static argument.

    Attributes:
      geom_ids: per bucket, the geom indices (into the model's geom arrays) drawn with that
        bucket's window.
      window_px: per bucket, the side of the square pixel window (even).
      mat_rgb: colour of the table/mat where no geom is hit.
    """

    geom_ids: tuple[tuple[int, ...], ...] = flax.struct.field(pytree_node=False)
    window_px: tuple[int, ...] = flax.struct.field(pytree_node=False)
    mat_rgb: tuple[int, int, int] = flax.struct.field(pytree_node=False, default=DEFAULT_MAT_RGB)

    @property
    def all_geom_ids(self) -> np.ndarray:
        """int [N]: every drawn geom index, bucket by bucket."""
        return np.array([g for ids in self.geom_ids for g in ids], dtype=np.int32)


def window_for_radius(radius_m: float, window_sizes: Sequence[int] = DEFAULT_WINDOW_SIZES) -> int:
    """Smallest window (pixels) that covers every pixel centre within ``radius_m`` of a point.

    The window of side W around the pixel containing the point covers all pixel centres within
    (W/2 - 1/2) pixels of it; one more half pixel is kept as a margin.
    """
    for w in sorted(window_sizes):
        if w % 2:
            raise ValueError(f"window sizes must be even, got {w}")
        if radius_m <= (w / 2 - 1) * ws.PIXEL_SIZE:
            return int(w)
    raise ValueError(
        f"a geom with footprint radius {radius_m:.3f} m needs a window larger than "
        f"{max(window_sizes)} px; pass larger window_sizes"
    )


def make_render_spec(
    geom_ids: Sequence[int] | np.ndarray,
    max_half_extent: Sequence[float] | np.ndarray,
    mat_rgb: tuple[int, int, int] = DEFAULT_MAT_RGB,
    window_sizes: Sequence[int] = DEFAULT_WINDOW_SIZES,
) -> RenderSpec:
    """Bucket the drawn geoms by the window their largest possible footprint needs.

    Args:
      geom_ids: int [N], indices of the box geoms to draw (e.g. ``box_geoms_in_groups``).
      max_half_extent: float [N] (one bound for all three half sizes) or [N, 3] (per axis), the
        largest half sizes each geom can have in any episode, metres.
      mat_rgb: table/mat colour, default (50, 50, 50).
      window_sizes: candidate even window sides in pixels, default (16, 32, 64, 128, 256, 512).
    Returns:
      A ``RenderSpec`` with one bucket per window size in use, smallest first.
    """
    ids = np.asarray(geom_ids, dtype=np.int64).reshape(-1)
    bound = np.asarray(max_half_extent, dtype=np.float64)
    if bound.ndim == 1:
        bound = np.repeat(bound[:, None], 3, axis=1)
    if bound.shape != (ids.size, 3):
        raise ValueError(f"max_half_extent must be [N] or [N, 3] for N={ids.size} geoms, got {bound.shape}")
    if np.any(bound < 0) or not np.all(np.isfinite(bound)):
        raise ValueError("max_half_extent must be finite and non-negative")
    if len(set(ids.tolist())) != ids.size or np.any(ids < 0):
        raise ValueError("geom_ids must be distinct non-negative indices")
    rgb = tuple(int(c) for c in mat_rgb)
    if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
        raise ValueError(f"mat_rgb must be three ints in [0, 255], got {mat_rgb}")
    windows = [window_for_radius(float(np.linalg.norm(b)), window_sizes) for b in bound]
    buckets = sorted(set(windows))
    return RenderSpec(
        geom_ids=tuple(tuple(int(g) for g, w in zip(ids, windows) if w == b) for b in buckets),
        window_px=tuple(buckets),
        mat_rgb=rgb,
    )


def box_geoms_in_groups(model: mujoco.MjModel, groups: Sequence[int] = RENDERED_GROUPS) -> np.ndarray:
    """int [N]: indices of the geoms of ``model`` in ``groups``; raises if one is not a box.

    Default groups (1, 2): objects and visual-only markers (project convention: 0 table and mat,
    3 robot, never drawn).
    """
    ids = np.flatnonzero(np.isin(model.geom_group, np.asarray(groups)))
    bad = ids[model.geom_type[ids] != mujoco.mjtGeom.mjGEOM_BOX]
    if bad.size:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or str(g) for g in bad]
        raise ValueError(f"only box geoms can be rendered; non-box geoms in groups {tuple(groups)}: {names}")
    return ids.astype(np.int32)


def box_top_height(dx: jax.Array, dy: jax.Array, pos_z: jax.Array, rot: jax.Array, half: jax.Array):
    """Highest point where the vertical line through (x, y) meets an oriented box.

    A world point p is inside the box iff ``|rot^T (p - pos)|_i <= half_i`` for i = 0, 1, 2.
    On the vertical line, local coordinate i is ``q_i + r_i (z - pos_z)`` with
    ``q_i = rot[0, i] dx + rot[1, i] dy`` and ``r_i = rot[2, i]``; slab i bounds ``z - pos_z`` to
    ``[(-h_i - s_i q_i) / |r_i|, (h_i - s_i q_i) / |r_i|]`` (s_i = sign r_i), and the line meets
    the box iff the three intervals intersect. Written per axis (no trailing axis of 3), which
    XLA:CPU vectorises about 9x better than a [..., 3] formulation.

    Args:
      dx, dy: x - pos_x and y - pos_y, broadcastable to each other (e.g. [1, W] and [W, 1]).
      pos_z: scalar box centre height; rot: [3, 3] box-to-world rotation (columns are the box
        axes, as ``geom_xmat``); half: [3] half sizes.
    Returns:
      (top, hit): float32 top height in world z (meaningless where not hit) and bool, both of
      the broadcast shape of dx and dy.
    """
    r = rot[2]
    inv = jnp.where(r < 0, -1.0, 1.0) / jnp.maximum(jnp.abs(r), _AXIS_EPS)  # s_i / |r_i|
    a, b, c = rot[0] * inv, rot[1] * inv, half * jnp.abs(inv)
    upper = lower = None
    for i in range(3):
        q = a[i] * dx + b[i] * dy
        upper = c[i] - q if upper is None else jnp.minimum(upper, c[i] - q)
        lower = -c[i] - q if lower is None else jnp.maximum(lower, -c[i] - q)
    return pos_z + upper, upper >= lower


def _window_pixels(center_xy: jax.Array, window: int):
    """Rows u [n, W] and columns v [n, W] of the W x W window around each centre [n, 2].

    A window that misses the image entirely (parked or non-finite geom) is moved to lie just
    outside it, within the canvas padding, so that it stays out of the image and in bounds.
    """
    u0, v0 = ws.xy_to_pixel(center_xy[:, 0], center_xy[:, 1])
    u_first = jnp.clip(u0 - window // 2, -window, ws.HEIGHT)
    v_first = jnp.clip(v0 - window // 2, -window, ws.WIDTH)
    off = jnp.arange(window, dtype=jnp.int32)
    return u_first[:, None] + off, v_first[:, None] + off


def render(
    spec: RenderSpec,
    geom_xpos: jax.Array,
    geom_xmat: jax.Array,
    geom_size: jax.Array,
    geom_rgb: jax.Array,
    geom_segid: jax.Array,
) -> Heightmap:
    """Heightmap of the spec's box geoms for one env (vmap for a batch; spec unbatched).

    Args:
      spec: which geoms to draw and their windows (``make_render_spec``).
      geom_xpos: float [G, 3] geom centres (``mjx.Data.geom_xpos``); G = model ngeom.
      geom_xmat: float [G, 3, 3] or [G, 9] geom-to-world rotations (``mjx.Data.geom_xmat``).
      geom_size: float [G, 3] box half sizes (``mjx.Model.geom_size``, may be per env).
      geom_rgb: uint8 [G, 3] colours.
      geom_segid: int32 [G] object index of each geom (several geoms may share one).
    Returns:
      ``Heightmap`` with rgb uint8 [320, 160, 3], height float32 [320, 160], segmentation int32
      [320, 160].
    """
    n_geom = geom_xpos.shape[0]
    chex.assert_shape(geom_xpos, (n_geom, 3))
    chex.assert_shape(geom_size, (n_geom, 3))
    chex.assert_shape(geom_rgb, (n_geom, 3))
    chex.assert_shape(geom_segid, (n_geom,))
    if geom_xmat.shape not in ((n_geom, 9), (n_geom, 3, 3)):
        raise ValueError(f"geom_xmat must be [{n_geom}, 3, 3] or [{n_geom}, 9], got {geom_xmat.shape}")
    if spec.all_geom_ids.size and int(spec.all_geom_ids.max()) >= n_geom:
        raise ValueError(f"spec draws geom {int(spec.all_geom_ids.max())} but only {n_geom} geoms are given")
    xmat = jnp.reshape(geom_xmat, (n_geom, 3, 3)).astype(jnp.float32)
    xpos = geom_xpos.astype(jnp.float32)
    size = geom_size.astype(jnp.float32)
    pad = max(spec.window_px, default=0)
    canvas_shape = (ws.HEIGHT + 2 * pad, ws.WIDTH + 2 * pad)

    windows = []  # per bucket: corners [n, 2] in the padded canvas, heights, drawn, geom ids
    for ids, window in zip(spec.geom_ids, spec.window_px):
        sel = np.asarray(ids, dtype=np.int32)
        pos = xpos[sel]
        u, v = _window_pixels(pos[:, :2], window)  # [n, W] each
        x, y = ws.pixel_to_xy(u.astype(jnp.float32), v.astype(jnp.float32))
        dx = (x - pos[:, :1])[:, None, :]  # [n, 1, W] along columns
        dy = (y - pos[:, 1:2])[:, :, None]  # [n, W, 1] along rows
        top, hit = jax.vmap(box_top_height)(dx, dy, pos[:, 2], xmat[sel], size[sel])  # [n, W, W]
        drawn = hit & (top > ws.Z_BOUNDS[0])
        corner = jnp.stack([u[:, 0], v[:, 0]], axis=1) + pad
        windows.append((corner, jnp.where(drawn, top, ws.Z_BOUNDS[0]), drawn, sel))

    # Block scatters (one index per window) into a canvas padded by the largest window, so every
    # window lies inside it; what lands in the padding is cut off. XLA:CPU moves blocks much
    # faster than per-pixel scatters (about 6x here).
    best = jnp.zeros(canvas_shape, jnp.float32)
    for corner, top, _, _ in windows:
        best = lax.scatter_max(best, corner, top, _WINDOW_SCATTER, mode=_IN_BOUNDS)
    winner = jnp.full(canvas_shape, -1, jnp.int32)
    for corner, top, drawn, sel in windows:
        shown = lax.gather(best, corner, _WINDOW_GATHER, slice_sizes=top.shape[1:], mode=_IN_BOUNDS)
        owner = jnp.where(drawn & (top == shown), jnp.asarray(sel)[:, None, None], -1)
        winner = lax.scatter_max(winner, corner, owner, _WINDOW_SCATTER, mode=_IN_BOUNDS)
    crop = (slice(pad, pad + ws.HEIGHT), slice(pad, pad + ws.WIDTH))
    best, winner = best[crop].reshape(-1), winner[crop].reshape(-1)
    return _assemble(spec.mat_rgb, best, winner, geom_rgb, geom_segid)


def _assemble(mat_rgb, height_flat, winner_flat, geom_rgb, geom_segid) -> Heightmap:
    """Heightmap from flat [H*W] heights and winning geom indices (-1: table)."""
    n_geom = geom_segid.shape[0]
    # Row n_geom of the lookup tables is the table, so one gather serves every pixel.
    slot = jnp.where(winner_flat >= 0, winner_flat, n_geom)
    rgb_table = jnp.concatenate([jnp.asarray(geom_rgb, jnp.uint8), jnp.asarray([mat_rgb], jnp.uint8)])
    seg_table = jnp.concatenate([jnp.asarray(geom_segid, jnp.int32), jnp.full((1,), -1, jnp.int32)])
    height = jnp.where(winner_flat >= 0, jnp.clip(height_flat, *ws.Z_BOUNDS), 0.0).astype(jnp.float32)
    return Heightmap(
        rgb=rgb_table[slot].reshape(ws.HEIGHT, ws.WIDTH, 3),
        height=height.reshape(ws.IMAGE_SHAPE),
        segmentation=seg_table[slot].reshape(ws.IMAGE_SHAPE),
    )


def rgba_to_uint8(rgba: jax.Array) -> jax.Array:
    """float [..., 4] (or [..., 3]) colours in [0, 1] -> uint8 [..., 3]."""
    return jnp.round(jnp.clip(rgba[..., :3], 0.0, 1.0) * 255.0).astype(jnp.uint8)


def render_from_data(spec: RenderSpec, model: mjx.Model, data: mjx.Data, geom_segid: jax.Array) -> Heightmap:
    """``render`` with poses from ``data`` and sizes and colours from ``model``.

    Args:
      spec: from ``make_render_spec``.
      model: MJX model; ``geom_size`` [G, 3] and ``geom_rgba`` [G, 4] (float in [0, 1], converted
        to uint8) are read, so per-env batched fields work under vmap.
      data: MJX data after kinematics (``geom_xpos`` [G, 3], ``geom_xmat`` [G, 3, 3]).
      geom_segid: int32 [G] object index per geom.
    Returns:
      ``Heightmap`` as ``render``.

    For per-env sizes and colours, vmap over a model whose ``geom_size``/``geom_rgba`` carry a
    leading env axis, with ``in_axes=(None, jax.tree.map(lambda _: None, model).replace(
    geom_size=0, geom_rgba=0), 0, None)``.
    """
    rgb = rgba_to_uint8(model.geom_rgba)
    return render(spec, data.geom_xpos, data.geom_xmat, model.geom_size, rgb, geom_segid)


def pixel_rays(start_z: float = 1.0):
    """Ray origins float32 [320 * 160, 3] at every pixel centre (row-major) at height start_z."""
    u, v = np.meshgrid(np.arange(ws.HEIGHT), np.arange(ws.WIDTH), indexing="ij")
    x, y = ws.pixel_to_xy(u.reshape(-1), v.reshape(-1))
    return np.stack([x, y, np.full_like(x, start_z)], axis=-1).astype(np.float32)


def render_with_mjx_ray(
    mjx_model: mjx.Model,
    mjx_data: mjx.Data,
    geomgroup: Sequence[int] = (1, 1, 1, 0, 0, 0),
    geom_segid: jax.Array | None = None,
    mat_rgb: tuple[int, int, int] = DEFAULT_MAT_RGB,
    start_z: float = 1.0,
) -> Heightmap:
    """Reference heightmap: ``mjx.ray`` straight down through every pixel centre.

    Rays start at ``start_z`` (default 1.0 m). Hits on group-0 geoms (table, mat) and misses are
    the table: height 0, segmentation -1, ``mat_rgb``. Any geom type ``mjx.ray`` supports is drawn.

    Args:
      mjx_model: MJX model of a scene with at least one material (``mjx.ray`` needs one).
      mjx_data: MJX data after kinematics.
      geomgroup: 6 flags, the geom groups rays can hit, default groups 0, 1 and 2.
      geom_segid: int32 [G] object index per geom; default: the geom index.
      mat_rgb: table/mat colour, default (50, 50, 50).
      start_z: ray start height, metres.
    Returns:
      ``Heightmap`` as ``render``.
    """
    pnt = jnp.asarray(pixel_rays(start_z))
    vec = jnp.array([0.0, 0.0, -1.0], jnp.float32)
    dist, geom = jax.vmap(lambda p: mjx.ray(mjx_model, mjx_data, p, vec, tuple(geomgroup), True, -1))(pnt)
    if geom_segid is None:
        geom_segid = jnp.arange(mjx_model.ngeom, dtype=jnp.int32)
    group = jnp.asarray(mjx_model.geom_group)[jnp.maximum(geom, 0)]
    hit = (geom >= 0) & (group != 0)
    winner = jnp.where(hit, geom, -1).astype(jnp.int32)
    return _assemble(mat_rgb, start_z - dist, winner, rgba_to_uint8(mjx_model.geom_rgba), geom_segid)
