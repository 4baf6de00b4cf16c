"""Workspace geometry: the one home of bounds, pixel size, heightmap layout and angle bins.

Conventions (Ravens; DESIGN section 2):
- World frame: z up, metres, robot base at the origin, table top at z = 0.
- Bounds: x in [0.25, 0.75], y in [-0.5, 0.5], z in [0, 0.28].
- Heightmap: ``HEIGHT`` = 320 rows x ``WIDTH`` = 160 columns, pixel size 0.003125 m.
  Row u <-> y, column v <-> x: ``u = floor((y - y_min) / PIXEL_SIZE)``,
  ``v = floor((x - x_min) / PIXEL_SIZE)``; pixel centres sit half a pixel inside.
- Angle bins: bin k of n covers the angle ``2 pi k / n`` (radians), k in [0, n).

Every function works on NumPy or JAX arrays of any leading shape (it only uses operators and
``jnp`` ufuncs), so it can be used inside ``jit``/``vmap`` and on the host alike.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

X_BOUNDS = (0.25, 0.75)
Y_BOUNDS = (-0.5, 0.5)
Z_BOUNDS = (0.0, 0.28)
BOUNDS = np.array([X_BOUNDS, Y_BOUNDS, Z_BOUNDS], dtype=np.float32)  # [3, 2]
PIXEL_SIZE = 0.003125
HEIGHT = 320  # rows, along y
WIDTH = 160  # columns, along x
IMAGE_SHAPE = (HEIGHT, WIDTH)
CENTER_XY = (0.5 * (X_BOUNDS[0] + X_BOUNDS[1]), 0.5 * (Y_BOUNDS[0] + Y_BOUNDS[1]))

PICK_ROTATIONS = 1
PLACE_ROTATIONS = 36
PUSH_ROTATIONS = 12
# High-level actions (the primitives the high-level policy chooses among): push, pick&place.
HIGH_LEVEL_PUSH = 0
HIGH_LEVEL_PICK_PLACE = 1
NUM_HIGH_LEVEL_ACTIONS = 2

# Network input normalisation (Ravens' statistics; DESIGN section 2).
COLOR_MEAN = 0.18877631
COLOR_STD = 0.07276466
DEPTH_MEAN = 0.00509261
DEPTH_STD = 0.00903967

assert round((X_BOUNDS[1] - X_BOUNDS[0]) / PIXEL_SIZE) == WIDTH
assert round((Y_BOUNDS[1] - Y_BOUNDS[0]) / PIXEL_SIZE) == HEIGHT


def pixel_to_xy(u, v):
    """World (x, y) of the centre of pixel (row u, column v).

    Args:
      u: row index, any shape (int or float).
      v: column index, same shape.
    Returns:
      (x, y), each of that shape.
    """
    x = X_BOUNDS[0] + (v + 0.5) * PIXEL_SIZE
    y = Y_BOUNDS[0] + (u + 0.5) * PIXEL_SIZE
    return x, y


def xy_to_pixel(x, y):
    """Pixel (row u, column v) containing world point (x, y); not clipped.

    Returns int32 arrays for array input (``jnp`` when the input is traced).
    """
    u = jnp.floor((jnp.asarray(y) - Y_BOUNDS[0]) / PIXEL_SIZE).astype(jnp.int32)
    v = jnp.floor((jnp.asarray(x) - X_BOUNDS[0]) / PIXEL_SIZE).astype(jnp.int32)
    return u, v


def pixel_in_image(u, v):
    """True where (u, v) is a valid pixel of the heightmap."""
    return (u >= 0) & (u < HEIGHT) & (v >= 0) & (v < WIDTH)


def xy_in_workspace(x, y):
    """True where (x, y) lies inside the workspace bounds."""
    return (x >= X_BOUNDS[0]) & (x <= X_BOUNDS[1]) & (y >= Y_BOUNDS[0]) & (y <= Y_BOUNDS[1])


def bin_to_angle(k, n_bins: int):
    """Angle in radians of bin ``k`` of ``n_bins`` (bin 0 is angle 0)."""
    return k * (2.0 * math.pi / n_bins)


def angle_to_bin(theta, n_bins: int):
    """Nearest of ``n_bins`` bins to angle ``theta`` (radians), wrapped to [0, n_bins)."""
    k = jnp.round(jnp.asarray(theta) / (2.0 * math.pi / n_bins)).astype(jnp.int32)
    return jnp.mod(k, n_bins)


def wrap_angle(theta):
    """Angle wrapped to [-pi, pi)."""
    return jnp.mod(theta + math.pi, 2.0 * math.pi) - math.pi


def normalize_color(rgb):
    """uint8 [..., 3] -> float32 with Ravens' colour statistics."""
    return (rgb.astype(jnp.float32) / 255.0 - COLOR_MEAN) / COLOR_STD


def normalize_height(height):
    """float [...] metres -> float32 with Ravens' depth statistics."""
    return (height.astype(jnp.float32) - DEPTH_MEAN) / DEPTH_STD


def network_input(rgb, height):
    """Ravens' 6-channel input [R, G, B, h, h, h]: [..., H, W, 3] uint8 + [..., H, W] -> [..., H, W, 6]."""
    h = normalize_height(height)[..., None]
    return jnp.concatenate([normalize_color(rgb), h, h, h], axis=-1)
