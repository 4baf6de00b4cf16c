"""Image ops in JAX: padding, rigid warps (rotation about a pixel), crops and rotated crops.

Used by the Transporter heads (DESIGN section 7) and by the Ravens augmentation (section 8).

Conventions (all functions):
- Images are ``[H, W, C]`` (or ``[H, W]`` where noted); pixels are given as (row, col) and
  pixel centres sit at integer coordinates, so the centre of an ``H x W`` image is
  ``((H - 1) / 2, (W - 1) / 2)``.
- Angles are radians in the frame (x = column, y = row). Since column <-> world x and row <->
  world y (``workspace``), a positive angle here is a positive world yaw (counter-clockwise seen
  from above in world coordinates). Displayed with row 0 at the top it looks clockwise:
  ``rotate(img, pi / 2)`` equals ``jnp.rot90(img, k=-1)`` for a square image about its centre.
- A rigid transform ``T(p) = pivot + R(theta) (p - pivot) + translation`` moves image content:
  the warped image satisfies ``out[T(p)] = img[p]``, computed by sampling
  ``out[q] = img[T^-1(q)]``. Samples outside the image take ``fill`` (a scalar or one value per
  channel).
- ``order`` 1 is bilinear (float images), 0 nearest (any dtype; Ravens uses nearest).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from hclm_jax import workspace


def rotation_angles(n_rotations: int) -> jax.Array:
    """Angles of the ``n_rotations`` bins (``workspace.bin_to_angle``): [n_rotations] float32."""
    return jnp.asarray(workspace.bin_to_angle(jnp.arange(n_rotations), n_rotations), jnp.float32)


def image_center(shape) -> jax.Array:
    """(row, col) of the centre of an image of spatial ``shape`` (H, W): [2] float32."""
    return jnp.asarray([(shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0], jnp.float32)


def pad(img: jax.Array, width, fill=0.0) -> jax.Array:
    """Pad the two spatial axes of ``img`` [H, W, ...] with the constant ``fill``.

    Args:
      img: [H, W] or [H, W, C].
      width: int (all four sides) or ((top, bottom), (left, right)).
      fill: scalar or [C] per-channel value.
    Returns:
      [H + top + bottom, W + left + right, ...].
    """
    if isinstance(width, int):
        width = ((width, width), (width, width))
    (top, bottom), (left, right) = width
    fill = jnp.asarray(fill, img.dtype)
    widths = ((top, bottom), (left, right)) + ((0, 0),) * (img.ndim - 2)
    # Pad (img - fill) with zeros and add fill back: a per-channel constant in one pass.
    return jnp.pad(img - fill, widths) + fill


def _sample(img: jax.Array, rows: jax.Array, cols: jax.Array, order: int, fill) -> jax.Array:
    """Sample ``img`` [H, W, C] at float positions ``rows``/``cols`` [...] -> [..., C]."""
    h, w = img.shape[:2]
    fill = jnp.broadcast_to(jnp.asarray(fill, img.dtype), img.shape[2:])

    def gather(r, c):
        valid = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        vals = img[jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)]
        return jnp.where(valid[..., None], vals, fill)

    if order == 0:
        r = jnp.floor(rows + 0.5).astype(jnp.int32)
        c = jnp.floor(cols + 0.5).astype(jnp.int32)
        return gather(r, c)
    if order != 1:
        raise ValueError(f"order must be 0 (nearest) or 1 (bilinear), got {order}")
    r0 = jnp.floor(rows)
    c0 = jnp.floor(cols)
    fr = (rows - r0)[..., None]
    fc = (cols - c0)[..., None]
    r0 = r0.astype(jnp.int32)
    c0 = c0.astype(jnp.int32)
    out = (1 - fr) * (1 - fc) * gather(r0, c0)
    out = out + (1 - fr) * fc * gather(r0, c0 + 1)
    out = out + fr * (1 - fc) * gather(r0 + 1, c0)
    out = out + fr * fc * gather(r0 + 1, c0 + 1)
    return out.astype(img.dtype)


def transform_pixel(pixel, theta, translation=(0.0, 0.0), pivot=(0.0, 0.0)) -> jax.Array:
    """Apply ``T(p) = pivot + R(theta) (p - pivot) + translation`` to pixel(s).

    Args:
      pixel: [..., 2] (row, col).
      theta: scalar angle (radians, module convention).
      translation: [2] (row, col) offset in pixels.
      pivot: [2] (row, col).
    Returns:
      [..., 2] float32 (row, col), not rounded.
    """
    p = jnp.asarray(pixel, jnp.float32) - jnp.asarray(pivot, jnp.float32)
    c, s = jnp.cos(theta), jnp.sin(theta)
    # In (x, y) = (col, row): x' = c x - s y, y' = s x + c y.
    row = s * p[..., 1] + c * p[..., 0]
    col = c * p[..., 1] - s * p[..., 0]
    out = jnp.stack([row, col], axis=-1)
    return out + jnp.asarray(pivot, jnp.float32) + jnp.asarray(translation, jnp.float32)


def _inverse_grid(out_rows: jax.Array, out_cols: jax.Array, theta, translation, pivot):
    """Source positions ``T^-1(q)`` of output positions ``q`` (float arrays of one shape)."""
    pr, pc = pivot[0], pivot[1]
    dr = out_rows - translation[0] - pr
    dc = out_cols - translation[1] - pc
    c, s = jnp.cos(theta), jnp.sin(theta)
    # R(-theta) in (x, y) = (col, row).
    src_c = c * dc + s * dr + pc
    src_r = -s * dc + c * dr + pr
    return src_r, src_c


def warp_rigid(img: jax.Array, theta, translation=(0.0, 0.0), pivot=None, order: int = 1,
               fill=0.0) -> jax.Array:
    """Rigidly transform the content of ``img`` by ``T`` (module docstring).

    Args:
      img: [H, W, C] or [H, W].
      theta: scalar angle (radians).
      translation: [2] (row, col) pixels.
      pivot: [2] (row, col); default the image centre.
      order: 1 bilinear, 0 nearest.
      fill: value outside the source image (scalar or [C]).
    Returns:
      an array of ``img``'s shape and dtype.
    """
    squeeze = img.ndim == 2
    if squeeze:
        img = img[..., None]
    h, w = img.shape[:2]
    pivot = image_center((h, w)) if pivot is None else jnp.asarray(pivot, jnp.float32)
    translation = jnp.asarray(translation, jnp.float32)
    rows, cols = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32),
                              indexing="ij")
    src_r, src_c = _inverse_grid(rows, cols, theta, translation, pivot)
    out = _sample(img, src_r, src_c, order, fill)
    return out[..., 0] if squeeze else out


def rotate(img: jax.Array, theta, pivot=None, order: int = 1, fill=0.0) -> jax.Array:
    """Rotate the content of ``img`` [H, W, C] by ``theta`` about ``pivot`` (default centre)."""
    return warp_rigid(img, theta, (0.0, 0.0), pivot, order, fill)


def rotate_many(img: jax.Array, thetas: jax.Array, pivot=None, order: int = 1,
                fill=0.0) -> jax.Array:
    """``rotate`` for each angle: [H, W, C], [R] -> [R, H, W, C] (vmap over angles)."""
    return jax.vmap(lambda t: rotate(img, t, pivot, order, fill))(thetas)


def crop(img: jax.Array, center, size: int, fill=0.0) -> jax.Array:
    """Crop of ``size x size`` with pixel ``center`` at index ``(size // 2, size // 2)``.

    Pixels outside ``img`` take ``fill``. ``center`` (int (row, col), may be traced) must lie
    inside the image.

    Args:
      img: [H, W, C].
      center: [2] int (row, col).
      size: crop side.
      fill: scalar or [C].
    Returns:
      [size, size, C]: rows ``center[0] - size // 2 .. center[0] - size // 2 + size - 1``.
    """
    half = size // 2
    padded = pad(img, size, fill)
    center = jnp.asarray(center, jnp.int32)
    start = center - half + size
    return jax.lax.dynamic_slice(padded, (start[0], start[1], 0), (size, size, img.shape[2]))


def rotated_crops(img: jax.Array, center, thetas: jax.Array, size: int, order: int = 1,
                  fill=0.0) -> jax.Array:
    """Crops around ``center`` of the image rotated about ``center`` by each angle.

    Equal, for each ``theta``, to cropping the image padded with ``fill`` (so that no content
    is lost at the border) after rotating it about ``center``, as Ravens does, i.e.
    ``crop(rotate(pad(img, size, fill), theta, center + size, fill=fill), center + size, size)``,
    but samples only the ``size x size`` window (Transporter place query, DESIGN section 7).

    Args:
      img: [H, W, C].
      center: [2] (row, col) pixel (int or float).
      thetas: [R] angles.
      size: crop side; the centre pixel is at index ``size // 2``.
    Returns:
      [R, size, size, C].
    """
    center = jnp.asarray(center, jnp.float32)
    offs = jnp.arange(size, dtype=jnp.float32) - size // 2
    rows, cols = jnp.meshgrid(offs + center[0], offs + center[1], indexing="ij")

    def one(theta):
        src_r, src_c = _inverse_grid(rows, cols, theta, jnp.zeros(2), center)
        return _sample(img, src_r, src_c, order, fill)

    return jax.vmap(one)(jnp.asarray(thetas, jnp.float32))

