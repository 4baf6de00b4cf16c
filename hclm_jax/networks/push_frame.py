"""Geometry of DLAN's rotated push maps: which image pixel each push-map pixel shows.

Push-map frame (how SEQ's region maps to pixels)
------------------------------------------------
Pixel coordinates are read in the world view: column v is world x (right), row u is world y (up);
``workspace`` fixes that row u <-> y and column v <-> x. A rotation by ``+rho`` is
counter-clockwise in this view, about the centre ``((H - 1) / 2, (W - 1) / 2)`` of the array
being rotated (pixel indices name pixel centres): the content at pixel p moves to
``c + Rot(rho) (p - c)`` (``rotate_pixel``).

DLAN's push Q map for angle bin k of K is computed on the observation rotated by
``push_frame_angle(k, K) = -2 pi k / K``, so that a push in world direction ``2 pi k / K``
(``workspace.bin_to_angle``) runs along **+v** (increasing column) in map k. On an array shown
with row 0 at the top (the usual image display, which mirrors world y), this is a rotation by
``+2 pi k / K`` counter-clockwise on screen. The maps are NOT rotated back: ``q_push[k, u, v]``
is the value of the push whose start lands at pixel (u, v) of rotated map k; the helpers
``image_to_push_map`` and ``push_map_to_image`` convert between image and map-k pixels
(nearest pixel). If DLAN pads the observation (e.g. 320x160 to 320x320) before rotating, the
shape passed here is the padded map's, and image pixels are offset by the padding.

SEQ's region in these frames is described in ``hclm_jax.algorithms.q_targets``.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

Array = jax.Array


def round_half_up(x: Array) -> Array:
    """Nearest integer, halves rounded up (int32, same shape)."""
    return jnp.floor(x + 0.5).astype(jnp.int32)


def rotate_pixel(u: Array, v: Array, theta: Array, shape: tuple[int, int]) -> tuple[Array, Array]:
    """Where pixel (u, v) of an [H, W] array lands when the array is rotated by ``theta``.

    Rotation counter-clockwise in the world view (v = x right, u = y up) about the array centre
    ``((H - 1) / 2, (W - 1) / 2)``; no rounding, no clipping.

    Args:
      u, v: row and column, any (equal) shape, int or float.
      theta: radians, broadcastable against u.
      shape: (H, W) of the array.
    Returns:
      (u', v') float32 arrays.
    """
    cu = 0.5 * (shape[0] - 1)
    cv = 0.5 * (shape[1] - 1)
    dx = jnp.asarray(v, jnp.float32) - cv
    dy = jnp.asarray(u, jnp.float32) - cu
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    return cu + sin * dx + cos * dy, cv + cos * dx - sin * dy


def push_frame_angle(k: Array, num_rotations: int) -> Array:
    """Rotation (radians, CCW in the world view) applied to the observation for push bin k: -2 pi k / K.

    With it, a push in world direction ``workspace.bin_to_angle(k, K)`` runs along +v in map k.
    """
    return -jnp.asarray(k, jnp.float32) * (2.0 * math.pi / num_rotations)


def nearest_inside(u: Array, v: Array, shape: tuple[int, int]) -> tuple[Array, Array, Array]:
    """Nearest int32 pixel of float (u, v) and whether it lies inside an array of ``shape``."""
    ui, vi = round_half_up(u), round_half_up(v)
    inside = (ui >= 0) & (ui < shape[0]) & (vi >= 0) & (vi < shape[1])
    return ui, vi, inside


def image_to_push_map(u: Array, v: Array, k: Array, num_rotations: int,
                      shape: tuple[int, int]) -> tuple[Array, Array, Array]:
    """Pixel of rotated push map k showing image pixel (u, v) (nearest; map and image share ``shape``).

    Returns:
      (u_k, v_k, inside): int32 pixel and bool, True where it lies inside the map.
    """
    uk, vk = rotate_pixel(u, v, push_frame_angle(k, num_rotations), shape)
    return nearest_inside(uk, vk, shape)


def push_map_to_image(u_k: Array, v_k: Array, k: Array, num_rotations: int,
                      shape: tuple[int, int]) -> tuple[Array, Array, Array]:
    """Image pixel shown at pixel (u_k, v_k) of rotated push map k (nearest): the push's start pixel.

    Returns:
      (u, v, inside): int32 pixel and bool, True where it lies inside the image.
    """
    u, v = rotate_pixel(u_k, v_k, -push_frame_angle(k, num_rotations), shape)
    return nearest_inside(u, v, shape)
