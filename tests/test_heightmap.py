"""Heightmap renderer: analytic scene facts, and agreement with mjx.ray, mj_ray and MuJoCo's renderer."""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hclm_jax import workspace as ws
from hclm_jax.env import heightmap as hm

S = 0.02  # cube half size
TILT = np.deg2rad(25.0)
TILTED_Z = S * (np.cos(TILT) + np.sin(TILT))  # resting on an edge
CAM_Z = 1.0

# Groups: 0 table and mat, 1 objects, 2 visual markers, 3 robot. Cubes c0..c6, then the marker and
# a parked cube; their object index is their order here. c4 sits on c5 (the upper cube has the
# lower geom index, so a merge that lets the larger index win shows up); the robot capsule hangs
# over c0; c6 crosses the image border at x = 0.25.
OBJECTS = [
    # name, pos, euler (deg, MuJoCo's default xyz), half sizes, rgba
    ("c0", (0.35, -0.30, S), (0, 0, 0), (S, S, S), (1, 0, 0)),
    ("c1", (0.45, -0.10, S), (0, 0, 30), (S, S, S), (0, 1, 0)),
    ("c2", (0.60, 0.10, TILTED_Z), (25, 0, 0), (S, S, S), (0, 0, 1)),
    ("c3", (0.50, 0.25, 0.03), (20, 0, 40), (S, S, S), (1, 1, 0)),
    ("c4", (0.65, -0.25, 3 * S), (0, 0, 45), (S, S, S), (1, 0, 1)),
    ("c5", (0.65, -0.25, S), (0, 0, 0), (S, S, S), (0, 1, 1)),
    ("c6", (0.255, 0.40, S), (0, 0, 10), (S, S, S), (1, 0.5, 0)),
    ("marker", (0.40, 0.30, 0.0005), (0, 0, 0), (0.03, 0.03, 0.0005), (0, 0.6, 0)),
    ("parked", (2.0, 0.0, S), (0, 0, 0), (S, S, S), (1, 1, 1)),
]
N_CUBES = 7
MARKER, PARKED = 7, 8
MAT_RGB = (50, 50, 50)


def _scene_xml() -> str:
    bodies = []
    for name, pos, euler, size, rgb in OBJECTS:
        group, col = (2, ' contype="0" conaffinity="0"') if name == "marker" else (1, "")
        bodies.append(
            f'<body name="{name}" pos="{pos[0]} {pos[1]} {pos[2]:.9f}" euler="{euler[0]} {euler[1]} {euler[2]}">'
            f'<geom name="{name}" type="box" size="{size[0]} {size[1]} {size[2]}" '
            f'rgba="{rgb[0]} {rgb[1]} {rgb[2]} 1" group="{group}"{col}/></body>'
        )
    cx, cy = ws.CENTER_XY
    half_x, half_y = (ws.X_BOUNDS[1] - ws.X_BOUNDS[0]) / 2, (ws.Y_BOUNDS[1] - ws.Y_BOUNDS[0]) / 2
    # An orthographic camera's fovy is the view's vertical extent in metres (image rows <-> y);
    # with a 320 x 160 image the horizontal extent is half of it, the x range.
    return f"""
<mujoco model="heightmap_test">
  <compiler angle="degree"/>
  <statistic extent="1" center="{cx} {cy} 0"/>
  <visual>
    <quality offsamples="0"/>
    <global offwidth="{ws.WIDTH}" offheight="{ws.HEIGHT}"/>
    <map znear="0.01" zfar="5"/>
  </visual>
  <asset><material name="matte" rgba="1 1 1 1"/></asset>
  <worldbody>
    <light pos="{cx} {cy} 2" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="{cx} {cy} {CAM_Z}" xyaxes="1 0 0 0 1 0" projection="orthographic" fovy="{2 * half_y}"/>
    <geom name="table" type="plane" size="2 2 0.1" material="matte" rgba=".8 .8 .8 1" group="0"/>
    <geom name="mat" type="box" pos="{cx} {cy} -0.0005" size="{half_x} {half_y} 0.0005" rgba=".2 .2 .2 1"
          group="0" contype="0" conaffinity="0"/>
    <geom name="robot" type="capsule" fromto="0.35 -0.30 0.10 0.35 -0.30 0.25" size="0.03"
          rgba=".5 .5 .5 1" group="3" contype="0" conaffinity="0"/>
    {"".join(bodies)}
  </worldbody>
</mujoco>
"""


@dataclasses.dataclass
class Scene:
    model: mujoco.MjModel
    data: mujoco.MjData
    mx: mjx.Model
    dx: mjx.Data
    ids: np.ndarray  # [N] drawn geom ids, object order
    segid: np.ndarray  # [G]
    spec: hm.RenderSpec


@pytest.fixture(scope="module")
def scene() -> Scene:
    model = mujoco.MjModel.from_xml_string(_scene_xml())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = hm.box_geoms_in_groups(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in ids]
    assert names == [o[0] for o in OBJECTS]
    segid = np.full(model.ngeom, -1, np.int32)
    segid[ids] = np.arange(ids.size)
    # Bounds put the geoms in three buckets, so that merging across windows is exercised: c0 and
    # c1 may grow (the batch test resizes them), c4 gets a loose bound, the rest are exact.
    bound = model.geom_size[ids].copy()
    bound[:2] = 0.03
    bound[4] = 0.06
    spec = hm.make_render_spec(ids, bound, mat_rgb=MAT_RGB)
    assert spec.window_px == (32, 64, 128) and spec.geom_ids[2] == (int(ids[4]),)
    return Scene(model, data, mjx.put_model(model), mjx.put_data(model, data), ids, segid, spec)


@pytest.fixture(scope="module")
def ray_ref():
    return jax.jit(hm.render_with_mjx_ray, static_argnames=("geomgroup", "mat_rgb"))


@pytest.fixture(scope="module")
def fast(scene) -> hm.Heightmap:
    out = jax.jit(hm.render_from_data)(scene.spec, scene.mx, scene.dx, scene.segid)
    return jax.tree.map(np.asarray, out)


@pytest.fixture(scope="module")
def reference(scene, ray_ref) -> hm.Heightmap:
    out = ray_ref(scene.mx, scene.dx, geomgroup=(1, 1, 1, 0, 0, 0), geom_segid=scene.segid, mat_rgb=MAT_RGB)
    return jax.tree.map(np.asarray, out)


def _pixel_xy():
    u, v = np.meshgrid(np.arange(ws.HEIGHT), np.arange(ws.WIDTH), indexing="ij")
    return ws.pixel_to_xy(u, v)  # each [H, W]


def _cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _footprint_polygon(pos, xmat, half):
    """Convex hull [K, 2] (counter-clockwise) of a box's 8 corners projected on the table."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    pts = (pos + (signs * half) @ xmat.T)[:, :2]
    pts = sorted(map(tuple, pts))

    def half_hull(points):
        out = []
        for p in points:
            while len(out) >= 2 and _cross2(np.subtract(out[-1], out[-2]), np.subtract(p, out[-2])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half_hull(pts) + half_hull(pts[::-1]))


def _polygon_mask_and_distance(poly, x, y):
    """Inside mask and distance to the boundary of a convex CCW polygon at points [H, W]."""
    inside = np.ones(x.shape, bool)
    dist = np.full(x.shape, np.inf)
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        e = b - a
        inside &= e[0] * (y - a[1]) - e[1] * (x - a[0]) >= 0
        t = np.clip(((x - a[0]) * e[0] + (y - a[1]) * e[1]) / (e @ e), 0, 1)
        dist = np.minimum(dist, np.hypot(x - a[0] - t * e[0], y - a[1] - t * e[1]))
    return inside, dist


def _footprints(scene):
    x, y = _pixel_xy()
    out = []
    for k, g in enumerate(scene.ids):
        xmat = scene.data.geom_xmat[g].reshape(3, 3)
        poly = _footprint_polygon(scene.data.geom_xpos[g], xmat, scene.model.geom_size[g])
        out.append(_polygon_mask_and_distance(poly, x, y))
    return out


def _assert_mask_within_one_pixel(mask, truth, dist):
    wrong = mask != truth
    assert truth.sum() > 0
    assert np.all(dist[wrong] <= ws.PIXEL_SIZE), f"{wrong.sum()} pixels off, max {dist[wrong].max():.4f} m"


def test_analytic_heights_footprints_and_colours(scene, fast):
    x, y = _pixel_xy()
    seg, height, rgb = fast.segmentation, fast.height, fast.rgb
    prints = _footprints(scene)
    for k in (0, 1, 2, 3, 4, 6, MARKER):
        _assert_mask_within_one_pixel(seg == k, *prints[k])
    # c5 is mostly under c4: the two together show the union of their footprints.
    union = prints[4][0] | prints[5][0]
    _assert_mask_within_one_pixel((seg == 4) | (seg == 5), union, np.minimum(prints[4][1], prints[5][1]))
    assert (seg == 5).sum() > 0

    # Flat tops: upright cubes 4 cm, the stacked cube 8 cm, the marker 1 mm.
    for k, top in [(0, 2 * S), (1, 2 * S), (4, 4 * S), (5, 2 * S), (6, 2 * S), (MARKER, 0.001)]:
        np.testing.assert_allclose(height[seg == k], top, atol=1e-3)
    # Tilted c2 (25 deg about x, on an edge): top = min of its two upper faces' planes.
    yy = y[seg == 2] - OBJECTS[2][1][1]
    upper_faces = [(S + yy * np.sin(TILT)) / np.cos(TILT), (S - yy * np.cos(TILT)) / np.sin(TILT)]
    top = TILTED_Z + np.minimum(*upper_faces)
    np.testing.assert_allclose(height[seg == 2], top, atol=1e-3)
    assert abs(height[seg == 2].max() - 2 * TILTED_Z) < 3e-3  # apex sampled within a pixel
    # c3 (tilted and yawed): every height between its bottom and its highest corner.
    c3_top = OBJECTS[3][1][2] + np.abs(scene.data.geom_xmat[scene.ids[3]].reshape(3, 3)[2]) @ np.full(3, S)
    assert np.all(height[seg == 3] <= c3_top + 1e-6) and height[seg == 3].max() > c3_top - 3e-3

    for k in list(range(N_CUBES)) + [MARKER]:
        expect = np.round(np.array(OBJECTS[k][4]) * 255).astype(np.uint8)
        assert np.all(rgb[seg == k] == expect), OBJECTS[k][0]

    # Table: height 0, segmentation -1, mat colour wherever no footprint is near.
    near = np.zeros(x.shape, bool)
    for inside, dist in prints[:PARKED]:
        near |= inside | (dist <= ws.PIXEL_SIZE)
    assert np.all(height[~near] == 0) and np.all(seg[~near] == -1) and np.all(rgb[~near] == MAT_RGB)
    assert np.all((seg == -1) == (height == 0))

    # Robot (group 3) never drawn: under the capsule the cube's top shows. Parked cube absent.
    u, v = ws.xy_to_pixel(0.35, -0.30)
    assert seg[u, v] == 0 and abs(height[u, v] - 2 * S) < 1e-6
    assert height.max() < 4 * S + 1e-6
    assert not np.any(seg == PARKED)
    assert fast.rgb.dtype == np.uint8 and fast.height.dtype == np.float32
    assert fast.segmentation.dtype == np.int32


def test_matches_mjx_ray(fast, reference):
    dh = np.abs(fast.height - reference.height)
    close = dh <= 5e-4
    objects = (fast.segmentation >= 0) | (reference.segmentation >= 0)
    assert close.mean() >= 0.995 and close[objects].mean() >= 0.995, (close.mean(), close[objects].mean())
    assert (dh <= 1e-4).mean() >= 0.995
    assert np.all(fast.segmentation[close] == reference.segmentation[close])
    assert np.all(fast.rgb[close] == reference.rgb[close])


def test_matches_mujoco_renderer_and_mj_ray(scene, fast):
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]
    renderer = mujoco.Renderer(scene.model, height=ws.HEIGHT, width=ws.WIDTH)
    try:
        renderer.enable_depth_rendering()
        renderer.update_scene(scene.data, camera="top", scene_option=opt)
        depth = renderer.render().copy()
    finally:
        renderer.close()
    # Image row 0 is the top of the view (+y); heightmap row 0 is y_min.
    rendered = np.clip(CAM_Z - depth[::-1], *ws.Z_BOUNDS)
    close = np.abs(rendered - fast.height) <= 1e-3
    objects = (fast.height > 0) | (rendered > 1e-3)
    assert close.mean() >= 0.99 and close[objects].mean() >= 0.99, (close.mean(), close[objects].mean())

    rng = np.random.default_rng(0)
    u = rng.integers(0, ws.HEIGHT, 300)
    v = rng.integers(0, ws.WIDTH, 300)
    centres = np.array([o[1][:2] for o in OBJECTS[:PARKED]])
    cu, cv = ws.xy_to_pixel(centres[:, 0], centres[:, 1])
    u = np.concatenate([u, np.clip(cu, 0, ws.HEIGHT - 1)])
    v = np.concatenate([v, np.clip(cv, 0, ws.WIDTH - 1)])
    x, y = ws.pixel_to_xy(u, v)
    group = np.array([1, 1, 1, 0, 0, 0], np.uint8)
    geom = np.zeros(1, np.int32)
    for i in range(u.size):
        start = np.array([x[i], y[i], CAM_Z])
        dist = mujoco.mj_ray(scene.model, scene.data, start, np.array([0.0, 0.0, -1.0]), group, 1, -1, geom)
        table = geom[0] < 0 or scene.model.geom_group[geom[0]] == 0
        assert abs(fast.height[u[i], v[i]] - (0.0 if table else CAM_Z - dist)) < 1e-4
        assert fast.segmentation[u[i], v[i]] == (-1 if table else scene.segid[geom[0]])


def test_vmapped_batch_of_envs(scene, ray_ref):
    g = scene.model.ngeom
    rgb0 = np.asarray(hm.rgba_to_uint8(scene.model.geom_rgba))
    size1 = scene.model.geom_size.copy()
    size1[scene.ids[0]] = (0.03, 0.015, 0.025)  # stays within the spec's 0.03 bound
    size1[scene.ids[1]] = (0.025, 0.025, 0.028)
    rgb1 = rgb0.copy()
    rgb1[scene.ids[:N_CUBES]] = rgb0[scene.ids[:N_CUBES]][::-1]
    sizes = np.stack([scene.model.geom_size, size1]).astype(np.float32)
    rgbs = np.stack([rgb0, rgb1])
    xpos = np.broadcast_to(scene.data.geom_xpos, (2, g, 3))
    xmat = np.broadcast_to(scene.data.geom_xmat, (2, g, 9))
    batched = jax.jit(jax.vmap(hm.render, in_axes=(None, 0, 0, 0, 0, None)))
    out = jax.tree.map(np.asarray, batched(scene.spec, xpos, xmat, sizes, rgbs, scene.segid))
    assert out.height.shape == (2, ws.HEIGHT, ws.WIDTH) and out.rgb.shape == (2, ws.HEIGHT, ws.WIDTH, 3)

    for b in range(2):
        rgba = np.concatenate([rgbs[b] / 255.0, np.ones((g, 1))], axis=1)
        mx = scene.mx.replace(geom_size=jnp.asarray(sizes[b]), geom_rgba=jnp.asarray(rgba, jnp.float32))
        ref = jax.tree.map(np.asarray, ray_ref(mx, scene.dx, geomgroup=(1, 1, 1, 0, 0, 0), geom_segid=scene.segid, mat_rgb=MAT_RGB))
        close = np.abs(out.height[b] - ref.height) <= 1e-4
        objects = (out.segmentation[b] >= 0) | (ref.segmentation >= 0)
        assert close.mean() >= 0.995 and close[objects].mean() >= 0.995
        assert np.all(out.segmentation[b][close] == ref.segmentation[close])
        assert np.all(out.rgb[b][close] == ref.rgb[close])
    # Env 1's c0 is 6 x 3 x 5 cm centred at z = 2 cm: top 4.5 cm, 19 x 9 pixels; c1 top 4.8 cm.
    seg1 = out.segmentation[1]
    np.testing.assert_allclose(out.height[1][seg1 == 0], 0.045, atol=1e-6)
    np.testing.assert_allclose(out.height[1][seg1 == 1], 0.048, atol=1e-6)
    assert (seg1 == 0).sum() == pytest.approx(0.06 * 0.03 / ws.PIXEL_SIZE**2, abs=30)
    assert np.all(out.rgb[1][seg1 == 0] == rgb1[scene.ids[0]])
    assert not np.array_equal(out.rgb[0], out.rgb[1])

    # The same batch through render_from_data with a per-env batched mjx.Model.
    rgba = np.concatenate([rgbs / 255.0, np.ones((2, g, 1))], axis=2).astype(np.float32)
    models = scene.mx.replace(geom_size=jnp.asarray(sizes), geom_rgba=jnp.asarray(rgba))
    axes = jax.tree.map(lambda _: None, scene.mx).replace(geom_size=0, geom_rgba=0)
    from_data = jax.jit(jax.vmap(hm.render_from_data, in_axes=(None, axes, None, None)))
    again = jax.tree.map(np.asarray, from_data(scene.spec, models, scene.dx, scene.segid))
    for field in ("rgb", "height", "segmentation"):
        np.testing.assert_array_equal(getattr(again, field), getattr(out, field))


def test_render_spec_buckets_and_validation():
    spec = hm.make_render_spec([5, 6, 9], [[0.02, 0.02, 0.02], [0.075, 0.075, 0.03], [0.01, 0.01, 0.01]], mat_rgb=(1, 2, 3))
    # Footprint radius |half| in pixels must fit in W/2 - 1: 11.1 px -> 32, 35.4 px -> 128, 5.5 px -> 16.
    assert spec.window_px == (16, 32, 128)
    assert spec.geom_ids == ((9,), (5,), (6,))
    assert spec.mat_rgb == (1, 2, 3) and hash(spec) == hash(hm.make_render_spec([5, 6, 9], [[0.02] * 3, [0.075, 0.075, 0.03], [0.01] * 3], (1, 2, 3)))
    assert hm.window_for_radius(15 * ws.PIXEL_SIZE) == 32 and hm.window_for_radius(15.01 * ws.PIXEL_SIZE) == 64
    with pytest.raises(ValueError, match="window"):
        hm.make_render_spec([0], [1.0])
    with pytest.raises(ValueError, match="max_half_extent"):
        hm.make_render_spec([0, 1], [0.02])
    with pytest.raises(ValueError, match="distinct"):
        hm.make_render_spec([0, 0], [0.02, 0.02])
    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="sphere" size=".1" group="1"/></worldbody></mujoco>')
    with pytest.raises(ValueError, match="box"):
        hm.box_geoms_in_groups(model)
