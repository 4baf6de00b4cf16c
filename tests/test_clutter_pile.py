"""The pile clutter layout (``ClutterConfig.layout="pile"``): start poses only, no physics.

A synthetic scene (4 cm blocks as targets, a wide low bowl beside them, 4 cm cubes) stands in for
a task's: ``drop_clutter`` only reads the templates' geom boxes and the layout, so nothing is
compiled and no MJCF is built.
"""
import dataclasses
import functools
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax.env import layout as L
from hclm_jax.env.tasks import clutter as C

H = C.CUBE_HALF
BOWL_HALF, BOWL_TOP = 0.06, 0.04


def _scene(n_targets: int, n_cubes: int):
    """Objects: targets (4 cm blocks, origin at mid-height), one bowl (origin on the table), cubes."""
    geoms, pos, size = [], [], []
    for i in range(n_targets + 1 + n_cubes):
        geoms.append(np.array([i]))
        is_bowl = i == n_targets
        pos.append([0.0, 0.0, BOWL_TOP / 2 if is_bowl else 0.0])
        size.append([BOWL_HALF, BOWL_HALF, BOWL_TOP / 2] if is_bowl else [H, H, H])
    model = SimpleNamespace(geom_pos=np.array(pos), geom_size=np.array(size))
    return SimpleNamespace(mj_model=model, ids=SimpleNamespace(object_geoms=tuple(geoms)))


@functools.lru_cache(maxsize=None)
def _compiled_drop(n_targets: int, n_cubes: int, config: C.ClutterConfig):
    """``(key, layout) -> layout`` of the pile drop, compiled once per shape and config."""
    scene = _scene(n_targets, n_cubes)
    targets = np.arange(n_targets)
    cubes = np.arange(n_targets + 1, n_targets + 1 + n_cubes)
    return jax.jit(lambda key, lay: C.drop_clutter(key, scene, lay, targets, cubes, config))


def _layout(target_xy, target_yaw, bowl_xy, n_cubes):
    n_t = len(target_xy)
    park = [[-0.6, 0.3 * i, H] for i in range(n_cubes)]
    pos = [[x, y, H] for x, y in target_xy] + [[*bowl_xy, 0.0]] + park
    yaw = list(target_yaw) + [0.0] * (1 + n_cubes)
    lay = L.Layout(pos=jnp.asarray(pos, jnp.float32), quat=L.yaw_quat(jnp.asarray(yaw)))
    targets = np.arange(n_t)
    cubes = np.arange(n_t + 1, n_t + 1 + n_cubes)
    return lay, targets, cubes


def _drop(key, n_cubes, target_xy, target_yaw=None, bowl_xy=(0.45, 0.05), **cfg):
    target_yaw = [0.0] * len(target_xy) if target_yaw is None else target_yaw
    lay, targets, cubes = _layout(target_xy, target_yaw, bowl_xy, n_cubes)
    config = C.ClutterConfig(n_additional=n_cubes, layout="pile", **cfg)
    out = _compiled_drop(len(target_xy), n_cubes, config)(key, lay)
    yaw = np.asarray(C.yaw_of_quat(out.quat))
    return np.asarray(out.pos), yaw, targets, cubes, config


def _squares_overlap(p, a, q, b, half_p, half_q):
    """Do two squares (centre xy, yaw, half side) overlap? Separating axis test."""
    def axes(t):
        return [np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])]

    def corners(c, t, h):
        u, v = axes(t)
        return np.array([c + sx * h * u + sy * h * v for sx in (-1, 1) for sy in (-1, 1)])

    cp, cq = corners(p, a, half_p), corners(q, b, half_q)
    for ax in axes(a) + axes(b):
        if max(cp @ ax) <= min(cq @ ax) or max(cq @ ax) <= min(cp @ ax):
            return False
    return True


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pile_cubes_never_start_inside_each_other_or_other_objects(seed):
    # Two blocks 9 cm apart (their piles meet) and a bowl 10 cm from the first: 16 cubes.
    target_xy = [(0.5, -0.2), (0.5, -0.11)]
    pos, yaw, targets, cubes, _ = _drop(jax.random.key(seed), 16, target_xy, [0.3, -0.5],
                                        bowl_xy=(0.4, -0.2))
    c = pos[cubes]
    assert np.isfinite(c).all()
    for i in range(len(cubes)):
        assert c[i, 2] - H > 0.0  # above the table
        for j in range(i):
            if abs(c[i, 2] - c[j, 2]) < 2 * H:
                assert not _squares_overlap(c[i, :2], yaw[cubes[i]], c[j, :2], yaw[cubes[j]], H, H), (i, j)
        for t in targets:
            if c[i, 2] - H < 2 * H:  # a cube level with a block must not start inside it
                assert not _squares_overlap(c[i, :2], yaw[cubes[i]], pos[t, :2], yaw[t], H, H), (i, t)
        bowl = pos[len(targets)]
        if c[i, 2] - H < BOWL_TOP:
            assert not _squares_overlap(c[i, :2], yaw[cubes[i]], bowl[:2], 0.0, H, BOWL_HALF), i


def test_pile_fills_cover_ring_top_then_outer():
    # One target, always covered: 1 cover, 8 ring, 4 top, then 3 of the outer ring.
    pos, yaw, targets, cubes, cfg = _drop(jax.random.key(0), 16, [(0.5, -0.25)], [0.4],
                                          bowl_xy=(0.45, 0.3), cover_prob=1.0)
    c = pos[cubes]
    g = cfg.pile_gap
    rel = c[:, :2] - pos[0, :2]
    rot = np.array([[math.cos(0.4), math.sin(0.4)], [-math.sin(0.4), math.cos(0.4)]])
    local = rel @ rot.T  # in the target's frame
    # Each layer a gap above the one below: the ring's tops (2 H + g) and the block's (2 H).
    cover = np.isclose(c[:, 2], 2 * H + g + g + H, atol=1e-5)
    top = np.isclose(c[:, 2], 3 * H + 2 * g + H + g + H, atol=1e-5)  # on the cover's top
    table = np.isclose(c[:, 2], H + g, atol=1e-5)
    assert cover.sum() == 1 and top.sum() == 4 and table.sum() == 11
    assert np.abs(local[cover]).max() <= cfg.cover_offset + cfg.pile_jitter + 1e-6
    cheb = np.abs(local[table]).max(axis=1) / cfg.pile_pitch  # ring at 1 pitch, outer at 2
    assert np.sum(np.abs(cheb - 1) < 0.06) == 8 and np.sum(np.abs(cheb - 2) < 0.06) == 3
    np.testing.assert_allclose(np.abs(local[top]), cfg.pile_pitch / 2, atol=cfg.pile_jitter + 1e-6)
    # Ring, top and outer cubes are turned like the target (within the jitter).
    d_yaw = C.angle_diff(yaw[cubes][~cover], 0.4, math.pi / 2)
    assert float(jnp.max(d_yaw)) <= C.PILE_YAW_JITTER + 1e-5


def test_pile_without_cover_leaves_the_centre_clear_at_six_cubes():
    # cover_prob 0: 6 cubes all on the table beside the target, none within a cube of its centre;
    # 16 cubes put the top layer on the target (its centre covered by their corners).
    for n, on_table in ((6, 6), (16, 12)):  # 16: ring 8, top 4, outer 4
        pos, _, _, cubes, cfg = _drop(jax.random.key(1), n, [(0.5, -0.25)], cover_prob=0.0)
        c = pos[cubes]
        assert np.isclose(c[:, 2], H + cfg.pile_gap, atol=1e-5).sum() == on_table
        d = np.linalg.norm(c[:, :2] - pos[0, :2], axis=1)
        assert d.min() > (cfg.pile_pitch / 2 if n == 16 else cfg.pile_pitch) - 0.004


def test_pile_cover_share_follows_cover_prob():
    # 6 targets spread over the right half, one cube each: the cover slot is the only first slot,
    # so the covered share of 6 x 20 targets estimates cover_prob = 0.5.
    xy = [(0.35 + 0.15 * (i % 3), -0.15 - 0.2 * (i // 3)) for i in range(6)]
    covered = 0
    for s in range(20):
        pos, _, targets, cubes, cfg = _drop(jax.random.key(10 + s), 6, xy, bowl_xy=(0.45, 0.3))
        covered += int(np.sum(pos[cubes, 2] > 2 * H + H))
    assert 0.35 < covered / 120 < 0.65


def test_pile_config_is_checked():
    with pytest.raises(ValueError, match="layout"):
        C.ClutterConfig(layout="heap")
    with pytest.raises(ValueError, match="pile_pitch"):
        C.ClutterConfig(pile_pitch=0.042)
    with pytest.raises(ValueError, match="cover_prob"):
        C.ClutterConfig(cover_prob=1.5)
    assert C.ClutterConfig().layout == "column"  # every result so far used the column drop


@pytest.mark.slow
def test_pile_settles_in_place_on_a_real_task():
    # cluttered-place-red-in-green, 16 cubes, the pile: after the reset's settle no cube has left
    # the workspace, no red block has moved by more than 5 mm, and some cube rests on a red
    # block or beside it (within 6 cm) in every scene with a red block in the workspace.
    from hclm_jax.env import env as E
    from hclm_jax.env import tasks as T
    from hclm_jax import workspace as ws

    cfg = T.config_with_clutter("cluttered-place-red-in-green", 16)
    cfg = dataclasses.replace(cfg, clutter=dataclasses.replace(cfg.clutter, layout="pile"))
    env = E.Env(T.make("cluttered-place-red-in-green", cfg))
    task, scene = env.task, env.scene
    keys = jax.random.split(jax.random.key(4), 2)
    lay0 = jax.vmap(lambda k: task.init(k, scene, env._default_fields)[0])(keys)
    st = jax.jit(jax.vmap(env.reset))(keys)
    xpos = np.asarray(st.pstate.data.xpos)
    cubes = xpos[:, scene.ids.body[task.clutter]]
    red = xpos[:, scene.ids.body[task.red]]
    red0 = np.asarray(lay0.pos)[:, task.red]
    in_ws = np.asarray(ws.xy_in_workspace(red0[..., 0], red0[..., 1]))
    assert np.asarray(ws.xy_in_workspace(cubes[..., 0], cubes[..., 1])).all()
    moved = np.linalg.norm(red[..., :2] - red0[..., :2], axis=-1)
    assert (moved[in_ws] < 0.005).all()
    near = np.linalg.norm(cubes[:, :, None, :2] - red[:, None, :, :2], axis=-1) < 0.06
    assert (near.sum(axis=1)[in_ws] >= 1).all()
