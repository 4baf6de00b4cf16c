import numpy as np

from hclm_jax import workspace as ws


def test_pixel_world_round_trip():
    u = np.arange(ws.HEIGHT)[:, None].repeat(ws.WIDTH, 1)
    v = np.arange(ws.WIDTH)[None, :].repeat(ws.HEIGHT, 0)
    x, y = ws.pixel_to_xy(u, v)
    uu, vv = ws.xy_to_pixel(x, y)
    np.testing.assert_array_equal(np.asarray(uu), u)
    np.testing.assert_array_equal(np.asarray(vv), v)
    # Corners: rows follow y, columns follow x (Ravens layout).
    assert np.isclose(x[0, 0], ws.X_BOUNDS[0] + ws.PIXEL_SIZE / 2)
    assert np.isclose(y[-1, 0], ws.Y_BOUNDS[1] - ws.PIXEL_SIZE / 2)
    assert ws.pixel_in_image(np.int32(319), np.int32(159))
    assert not ws.pixel_in_image(np.int32(320), np.int32(0))
    assert not ws.pixel_in_image(np.int32(0), np.int32(-1))


def test_angle_bins():
    for n in (1, 12, 36):
        k = np.arange(n)
        np.testing.assert_array_equal(np.asarray(ws.angle_to_bin(ws.bin_to_angle(k, n), n)), k)
    assert int(ws.angle_to_bin(2 * np.pi - 1e-4, 12)) == 0
    assert int(ws.angle_to_bin(-np.pi / 6, 12)) == 11
    assert np.isclose(float(ws.wrap_angle(3 * np.pi)), -np.pi)


def test_network_input_normalisation():
    rgb = np.full((2, 3, 3), 255, np.uint8)
    h = np.full((2, 3), ws.DEPTH_MEAN, np.float32)
    x = np.asarray(ws.network_input(rgb, h))
    assert x.shape == (2, 3, 6)
    np.testing.assert_allclose(x[..., 0], (1 - ws.COLOR_MEAN) / ws.COLOR_STD, rtol=1e-6)
    np.testing.assert_allclose(x[..., 3:], 0.0, atol=1e-6)
