"""Image ops: rotation conventions, round trips, crops at borders, rotated crops."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax.networks import image_ops


@pytest.fixture(scope="module")
def square():
    return jnp.asarray(np.random.default_rng(0).normal(size=(12, 12, 3)), jnp.float32)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_rotate_by_90_equals_rot90(square, k):
    # Positive angle = positive world yaw in (x = col, y = row) = clockwise on screen = rot90(-k).
    out = image_ops.rotate(square, k * math.pi / 2)
    np.testing.assert_allclose(out, jnp.rot90(square, k=-k, axes=(0, 1)), atol=1e-5)
    back = image_ops.rotate(square, -k * math.pi / 2)
    np.testing.assert_allclose(back, jnp.rot90(square, k=k, axes=(0, 1)), atol=1e-5)


def test_rotation_direction_matches_transform_pixel():
    img = jnp.zeros((9, 9, 1)).at[4, 7, 0].set(1.0)  # 3 px along +x (col) from the centre
    out = image_ops.rotate(img, math.pi / 2, order=0)
    moved = image_ops.transform_pixel(jnp.array([4, 7]), math.pi / 2, pivot=(4.0, 4.0))
    np.testing.assert_allclose(moved, [7.0, 4.0], atol=1e-5)  # +x -> +y (row)
    assert float(out[7, 4, 0]) == 1.0 and float(out.sum()) == 1.0


@pytest.mark.parametrize("theta_deg", [17.0, 45.0, 133.0])
def test_rotate_back_is_identity_inside_valid_region(theta_deg):
    # Bilinear interpolation reproduces affine images exactly, so a round trip must too
    # wherever both passes sampled inside the image.
    h, w = 15, 11
    rows, cols = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32),
                              indexing="ij")
    img = jnp.stack([0.3 * rows - 0.7 * cols + 2.0, 1.1 * cols + 0.2 * rows], -1)
    theta = math.radians(theta_deg)
    pivot = (6.0, 4.0)
    back = image_ops.rotate(image_ops.rotate(img, theta, pivot), -theta, pivot)
    ones = jnp.ones((h, w, 1))
    valid = image_ops.rotate(image_ops.rotate(ones, theta, pivot), -theta, pivot)[..., 0] > 1 - 1e-5
    assert int(valid.sum()) > 20
    np.testing.assert_allclose(back[valid], img[valid], atol=1e-4)


def test_rotate_many_is_vmapped_rotate(square):
    thetas = jnp.array([0.0, 0.3, -1.2])
    many = image_ops.rotate_many(square, thetas, (5.0, 6.0))
    for i, t in enumerate(thetas):
        np.testing.assert_allclose(many[i], image_ops.rotate(square, t, (5.0, 6.0)), atol=1e-6)
    np.testing.assert_allclose(many[0], square, atol=1e-6)


def test_pad_per_channel_fill():
    img = jnp.ones((2, 3, 2))
    out = image_ops.pad(img, ((1, 0), (0, 2)), fill=jnp.array([5.0, -1.0]))
    assert out.shape == (3, 5, 2)
    np.testing.assert_array_equal(out[0, :, 0], 5.0)
    np.testing.assert_array_equal(out[:, 3:, 1], -1.0)
    np.testing.assert_array_equal(out[1:, :3], 1.0)


def test_crop_at_borders():
    img = jnp.arange(6 * 5, dtype=jnp.float32).reshape(6, 5, 1)
    c = image_ops.crop(img, jnp.array([0, 0]), 4, fill=-1.0)
    # Centre pixel at index (2, 2); rows -2..1, cols -2..1.
    assert c.shape == (4, 4, 1)
    np.testing.assert_array_equal(c[:2, :, 0], -1.0)
    np.testing.assert_array_equal(c[:, :2, 0], -1.0)
    np.testing.assert_array_equal(c[2:, 2:, 0], img[:2, :2, 0])
    c = image_ops.crop(img, jnp.array([5, 4]), 4, fill=-1.0)
    np.testing.assert_array_equal(c[:3, :3, 0], img[3:, 2:, 0])
    np.testing.assert_array_equal(c[3, :, 0], -1.0)
    np.testing.assert_array_equal(c[:, 3, 0], -1.0)
    c = jax.jit(image_ops.crop, static_argnums=2)(img, jnp.array([3, 2]), 2)
    np.testing.assert_array_equal(c[..., 0], img[2:4, 1:3, 0])


@pytest.mark.parametrize("order", [0, 1])
def test_rotated_crops_equal_crop_of_rotated_image(square, order):
    center = jnp.array([2, 9])
    thetas = image_ops.rotation_angles(6)
    crops = image_ops.rotated_crops(square, center, thetas, 6, order=order, fill=0.5)
    for i, t in enumerate(thetas):
        padded = image_ops.pad(square, 6, 0.5)
        ref = image_ops.crop(image_ops.rotate(padded, t, (center + 6).astype(jnp.float32), order,
                                              0.5), center + 6, 6)
        np.testing.assert_allclose(crops[i], ref, atol=1e-5)


def test_warp_rigid_translation_and_2d():
    img = jnp.zeros((8, 8)).at[2, 3].set(1.0)
    out = image_ops.warp_rigid(img, 0.0, (3.0, -1.0), order=0)
    assert out.shape == (8, 8) and float(out[5, 2]) == 1.0 and float(out.sum()) == 1.0
