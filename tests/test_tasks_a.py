"""block-insertion, place-red-in-green, align-box-corner (clean and cluttered) and the clutter helper.

Compile budget: per task one batched clean env (B = 10: reset, step, oracle) whose rollout is
shared by the tests below, and one batched cluttered env (B = 2, the first two seeds of the
clean batch). Progress is tested on constructed poses without physics (no compile).
"""
import functools
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace as ws
from hclm_jax.env import env as E
from hclm_jax.env import tasks as T
from hclm_jax.env.tasks import align_box_corner as ABC
from hclm_jax.env.tasks import block_insertion as BI
from hclm_jax.env.tasks import clutter as C
from hclm_jax.env.tasks import place_red_in_green as PRG

TASKS = ("block-insertion", "place-red-in-green", "align-box-corner")
SINGLE_STEP = ("block-insertion", "align-box-corner")
N_EPISODES = 10
SEED = 0


def _keys(n):
    return jax.random.split(jax.random.PRNGKey(SEED), n)


def _oracle_fn(task, scene):
    def one(key, st):
        a = task.oracle(key, scene, st.pstate, st.fields, st.obs, st.goal)
        return a.p0, a.p1, a.rot, a.valid

    return jax.jit(jax.vmap(one))


def _visible_targets(task, seg):
    """[B] visible pixels of the task's target objects."""
    seg = np.asarray(seg)
    return np.isin(seg, task.targets).sum(axis=(-2, -1))


@functools.lru_cache(maxsize=None)
def _env(name):
    return E.Env(T.make(name))


@functools.lru_cache(maxsize=None)
def _rollout(name):
    """Oracle episodes of a task, batched; the record every test of the task reads."""
    env = _env(name)
    task = env.task
    benv = E.BatchedEnv(env)
    oracle = _oracle_fn(task, env.scene)
    B = N_EPISODES
    st = benv.reset(_keys(B))
    first = st
    done = np.zeros(B, bool)
    succ = np.zeros(B, bool)
    succ_step = np.full(B, -1)
    progress = []
    for t in range(task.max_steps):
        p0, p1, rot, valid = oracle(jax.random.split(jax.random.PRNGKey(1), B), st)
        valid = np.asarray(valid)
        invalid = ~valid & ~done
        done |= invalid  # "no visible target" ends the episode as a failure
        st = benv.step(st, E.Action.make(np.ones(B, np.int32), p0, p1, rot))
        newly = ~done & np.asarray(st.done)
        succ_step[newly & np.asarray(st.success)] = t + 1
        succ |= newly & np.asarray(st.success)
        done |= newly
        progress.append(np.where(done & ~newly, np.nan, np.asarray(st.progress)))
        if done.all():
            break
    return SimpleNamespace(task=task, env=env, first=first, last=st, succ=succ, succ_step=succ_step,
                           progress=np.stack(progress))


@functools.lru_cache(maxsize=None)
def _cluttered(name):
    task = T.make("cluttered-" + name)
    env = E.Env(task)
    benv = E.BatchedEnv(env)
    st = benv.reset(_keys(N_EPISODES)[:2])
    p0, p1, rot, valid = _oracle_fn(task, env.scene)(_keys(2), st)
    st2 = benv.step(st, E.Action.make(np.ones(2, np.int32), p0, p1, rot))
    return SimpleNamespace(task=task, env=env, first=st, after=st2, valid=np.asarray(valid))


# -- registry and configs (no compile) -----------------------------------------------------------

def test_registry_makes_all_six_names():
    for name in TASKS:
        for full in (name, "cluttered-" + name):
            assert full in T.names()
            task = T.make(full)
            assert task.name == full
            assert task.max_steps >= 1
        clean, clut = T.make(name), T.make("cluttered-" + name)
        n = C.ClutterConfig().n_additional
        assert clut.pool == clean.pool + (("block", n),)
        assert clean.reset_settle_steps == 0 and clut.reset_settle_steps == C.ClutterConfig().settle_steps
        np.testing.assert_array_equal(clut.clutter, np.arange(C.pool_size(clean.pool), C.pool_size(clean.pool) + n))
    assert [T.make(n).max_steps for n in TASKS] == [3, 10, 3]
    assert [T.make("cluttered-" + n).max_steps for n in TASKS] == [8, 12, 8]


def test_registry_errors_are_clear():
    with pytest.raises(ValueError, match="valid tasks: .*block-insertion.*cluttered-align-box-corner"):
        T.make("block-insertoin")
    with pytest.raises(TypeError, match="BlockInsertionConfig"):
        T.make("block-insertion", PRG.default_config())
    assert T.default_config("cluttered-align-box-corner") == ABC.default_config()
    assert T.default_config("block-insertion") is not T.default_config("block-insertion")


def test_config_validation():
    for bad in (5, 17, 6.5):
        with pytest.raises(ValueError, match="n_additional"):
            C.ClutterConfig(n_additional=bad)
    with pytest.raises(ValueError, match="spacing"):
        C.ClutterConfig(spacing=0.03)
    with pytest.raises(ValueError, match="size_low"):
        ABC.AlignBoxCornerConfig(size_low=(0.2, 0.05, 0.01))
    with pytest.raises(ValueError, match="max_bowls"):
        PRG.PlaceRedInGreenConfig(max_bowls=0)
    cfg = BI.BlockInsertionConfig(clutter=C.ClutterConfig(n_additional=16))
    assert T.make("cluttered-block-insertion", cfg).pool[-1] == ("block", 16)


def test_every_task_config_shares_the_base():
    """Every task's config is a ``TaskConfig`` (episode lengths, edge margin, clutter and their
    checks in one place), and a task reads its pool, clutter cubes, episode length and reset
    settling from it."""
    import dataclasses

    from hclm_jax.env.tasks.base import TaskConfig

    for name in T.names():
        cfg = T.default_config(name)
        assert isinstance(cfg, TaskConfig)
        assert [f.name for f in dataclasses.fields(cfg)][:4] == [
            "max_steps", "cluttered_max_steps", "edge_margin", "clutter"]
        for field in ("max_steps", "cluttered_max_steps"):
            with pytest.raises(ValueError, match=f"{type(cfg).__name__}.{field} must be >= 1, got 0"):
                dataclasses.replace(cfg, **{field: 0})
    cfg = BI.default_config()
    base = (("l_block", 1), ("l_fixture", 1))
    assert cfg.pool(base, False) == base and cfg.pool(base, True) == base + (("block", 6),)
    np.testing.assert_array_equal(cfg.clutter_objects(base, True), np.arange(2, 8))
    assert cfg.clutter_objects(base, False).shape == (0,)
    assert (cfg.episode_steps(False), cfg.episode_steps(True)) == (3, 8)
    assert (cfg.reset_settle_steps(False), cfg.reset_settle_steps(True)) == (0, 150)


def test_drop_clutter_columns_never_interpenetrate():
    scene = SimpleNamespace()
    n_obj = 2 + 16
    pos = jnp.tile(jnp.array([[-0.6, 0.0, 0.0]]), (n_obj, 1))
    pos = pos.at[0].set(jnp.array([0.5, -0.2, 0.02])).at[1].set(jnp.array([0.53, -0.22, 0.02]))
    from hclm_jax.env import layout as L

    lay = L.Layout(pos=pos, quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (n_obj, 1)))
    cfg = C.ClutterConfig(n_additional=16)
    out = C.drop_clutter(jax.random.PRNGKey(3), scene, lay, np.array([0, 1]), np.arange(2, 18), cfg)
    p = np.asarray(out.pos[2:])
    assert (p[:, 2] >= 0.04 + cfg.drop_height - 1e-6).all()  # above the targets' tops
    d_xy = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=-1)
    d_z = np.abs(p[:, None, 2] - p[None, :, 2])
    clash = (d_xy < 2 * math.sqrt(2) * 0.02) & (d_z < 0.04) & ~np.eye(16, dtype=bool)
    assert not clash.any()
    near = np.linalg.norm(p[:, :2] - np.array([0.515, -0.21]), axis=1)
    assert (near < 0.03 + 2 * cfg.spread + 0.01).all()
    # A parked target gets no cubes; with no target in the workspace nothing moves.
    lay2 = L.Layout(pos=lay.pos.at[0, 0].set(-0.6).at[1, 0].set(-0.6), quat=lay.quat)
    out2 = C.drop_clutter(jax.random.PRNGKey(3), scene, lay2, np.array([0, 1]), np.arange(2, 18), cfg)
    np.testing.assert_array_equal(np.asarray(out2.pos), np.asarray(lay2.pos))


def test_pick_pixel_and_place_action():
    seg = jnp.full(ws.IMAGE_SHAPE, -1, jnp.int32).at[100:121, 40:81].set(3).at[100:104, 40:81].set(7)
    pix, n = C.pick_pixel(seg, 3)
    assert int(n) == 17 * 41
    assert (np.asarray(pix) == (112, 60)).all()  # centre of the visible (unoccluded) part
    # Held at an offset and turned by +90 degrees, the object lands on its target.
    obj_xy, yaw = jnp.array([0.45, -0.2]), 0.3
    target_xy, target_yaw = jnp.array([0.55, 0.2]), 0.3 + math.pi / 2
    p1, rot, ok = C.place_action(pix, obj_xy, yaw, target_xy, target_yaw)
    assert bool(ok) and int(rot) == 9
    px, py = ws.pixel_to_xy(*np.asarray(pix, float))
    cx, cy = ws.pixel_to_xy(*np.asarray(p1, float))
    d = np.asarray(obj_xy) - (px, py)
    landed = np.array([cx, cy]) + np.array([[0.0, -1.0], [1.0, 0.0]]) @ d
    assert np.linalg.norm(landed - np.asarray(target_xy)) < 0.0025



def test_pick_is_clear_only_when_no_other_object_is_in_the_cups_way():
    """A block (3) with a taller cube (7) lying on part of it: the pick pixel of the block's
    visible sliver next to the cube is not clear, nor is one beside a level neighbour; one
    with only lower things (table, a lower object) around it is."""
    seg = jnp.full(ws.IMAGE_SHAPE, -1, jnp.int32).at[100:113, 40:53].set(3)
    height = jnp.zeros(ws.IMAGE_SHAPE, jnp.float32).at[100:113, 40:53].set(0.04)
    pix, _ = C.pick_pixel(seg, 3)
    assert bool(C.pick_is_clear(seg, height, 3, pix))  # a lone block on the table
    lower = seg.at[113:118, 40:53].set(5)
    assert bool(C.pick_is_clear(lower, height.at[113:118, 40:53].set(0.02), 3, pix))
    covered = seg.at[100:110, 40:53].set(7)  # cube on the block's upper rows: 3 rows visible
    covered_h = height.at[100:110, 40:53].set(0.08)
    sliver, n = C.pick_pixel(covered, 3)
    assert int(n) == 3 * 13
    assert not bool(C.pick_is_clear(covered, covered_h, 3, sliver))
    level = seg.at[100:113, 53:58].set(6)  # a neighbour of the same height right beside it
    edge = jnp.array([106, 50], jnp.int32)
    assert not bool(C.pick_is_clear(level, height.at[100:113, 53:58].set(0.04), 3, edge))
    # The batched form agrees with the single ones.
    pixels, counts, clear = C.pick_pixels(covered, covered_h, [3, 7])
    np.testing.assert_array_equal(np.asarray(pixels[0]), np.asarray(sliver))
    assert [int(c) for c in counts] == [39, 130]
    assert [bool(c) for c in clear] == [False, True]
    # Oracles take the clear candidates when there are any, else every visible one.
    pick = lambda cand, ok: [bool(x) for x in C.prefer_clear(jnp.array(cand), jnp.array(ok))]  # noqa: E731
    assert pick([True, True, False], [False, True, True]) == [False, True, False]
    assert pick([True, False, True], [False, False, False]) == [True, False, True]
    assert pick([False, False], [True, True]) == [False, False]

# -- progress from constructed poses (no physics) ------------------------------------------------

def _fake_pstate(scene, poses):
    """A stand-in physics state: only ``data.xpos``/``data.xquat`` (what progress reads)."""
    nb = scene.mj_model.nbody
    xpos = np.zeros((nb, 3), np.float32)
    xpos[:, 0] = -0.6
    xquat = np.tile(np.array([1.0, 0, 0, 0], np.float32), (nb, 1))
    for obj, (x, y, yaw) in poses.items():
        b = scene.ids.body[obj]
        xpos[b] = (x, y, 0.02)
        xquat[b] = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
    return SimpleNamespace(data=SimpleNamespace(xpos=jnp.asarray(xpos), xquat=jnp.asarray(xquat)))


def test_block_insertion_progress():
    env = _env("block-insertion")
    task, scene = env.task, env.scene
    goal = {"xy": jnp.array([0.5, 0.2]), "yaw": jnp.float32(0.7)}
    prog = lambda x, y, yaw: float(task.progress(scene, _fake_pstate(scene, {0: (x, y, yaw)}), None, goal))
    assert prog(0.5, 0.2, 0.7) == 1.0
    assert prog(0.5, 0.2, 0.7 + 2 * math.pi) == 1.0
    assert prog(0.505, 0.195, 0.7 + math.radians(10)) == 1.0
    assert prog(0.5, 0.2, 0.7 + math.radians(30)) == 0.0
    assert prog(0.5, 0.2, 0.7 + math.pi) == 0.0  # no symmetry
    assert prog(0.5, 0.212, 0.7) == 0.0
    out = _fake_pstate(scene, {0: (0.5, -0.55, 0.0)})
    assert bool(task.failed(scene, out, goal))
    assert not bool(task.failed(scene, _fake_pstate(scene, {0: (0.5, -0.3, 0.0)}), goal))


def test_place_red_in_green_progress():
    env = _env("place-red-in-green")
    task, scene = env.task, env.scene
    goal = {"bowl_xy": jnp.array([[0.4, 0.2], [0.6, 0.2], [0.5, 0.4]]),
            "bowl_active": jnp.array([True, True, False]), "red_active": jnp.array([True, True, False])}
    red = task.red
    far = {red[0]: (0.4, -0.2, 0.0), red[1]: (0.5, -0.2, 0.0), red[2]: (0.5, 0.4, 0.0)}
    p = lambda poses: float(task.progress(scene, _fake_pstate(scene, {**far, **poses}), None, goal))
    assert p({}) == 0.0  # the inactive block sits in the inactive bowl: nothing counts
    assert p({red[0]: (0.42, 0.19, 1.0)}) == 0.5  # one of two red blocks in a bowl: its share
    assert p({red[0]: (0.42, 0.19, 1.0), red[1]: (0.6, 0.23, 0.3)}) == 1.0
    assert p({red[0]: (0.42, 0.19, 1.0), red[1]: (0.38, 0.21, 0.3)}) == 0.5  # one bowl, one block
    assert p({red[0]: (0.4, 0.26, 0.0)}) == 0.0  # 6 cm from the centre: not inside
    # A distractor block in a bowl does not count.
    assert p({task.dist_blocks[0]: (0.4, 0.2, 0.0)}) == 0.0


def test_align_box_corner_progress():
    env = _env("align-box-corner")
    task, scene = env.task, env.scene
    corner, phi, size = jnp.array([0.4, 0.1]), 0.4, jnp.array([0.12, 0.06])
    xy, yaw = ABC.target_poses(corner, phi, size)
    goal = {"xy": xy, "yaw": yaw, "size": jnp.array([0.12, 0.06, 0.03])}
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    main = np.asarray(corner) + rot @ np.array([0.06, 0.03])
    alt = np.asarray(corner) + rot @ np.array([0.03, 0.06])
    p = lambda x, y, a: float(task.progress(scene, _fake_pstate(scene, {0: (x, y, a)}), None, goal))
    assert p(*main, phi) == 1.0
    assert p(*main, phi + math.pi) == 1.0  # the same footprint turned over
    assert p(*alt, phi + math.pi / 2) == 1.0  # the alternative corner pose
    assert p(*alt, phi - math.pi / 2) == 1.0
    assert p(*alt, phi) == 0.0  # wrong orientation for that centre
    assert p(*main, phi + math.radians(30)) == 0.0
    assert p(*(main + [0.015, 0.0]), phi) == 0.0


# -- simulation: reset, step, render, oracle -----------------------------------------------------

@pytest.mark.parametrize("name", TASKS)
def test_clean_resets_steps_and_renders(name):
    r = _rollout(name)
    for st in (r.first, r.last):
        assert st.obs.rgb.shape == (N_EPISODES, ws.HEIGHT, ws.WIDTH, 3) and st.obs.rgb.dtype == jnp.uint8
        assert st.obs.height.shape == (N_EPISODES, ws.HEIGHT, ws.WIDTH)
        assert np.isfinite(np.asarray(st.obs.height)).all()
        assert np.isfinite(np.asarray(st.pstate.data.qpos)).all()
    assert (np.asarray(r.first.progress) == 0.0).all() and not np.asarray(r.first.done).any()
    # Every target in the workspace is visible at reset, static objects included.
    seg = np.asarray(r.first.obs.segmentation)
    xy = np.asarray(r.first.pstate.data.xpos)[:, r.env.scene.ids.body, :2]
    for b in range(N_EPISODES):
        for obj in range(r.env.scene.ids.n_objects):
            placed = ws.xy_in_workspace(xy[b, obj, 0], xy[b, obj, 1])
            assert bool(placed) == bool((seg[b] == obj).any()), (b, obj)
    assert not np.asarray(r.last.info["physics_failed"]).any()


@pytest.mark.parametrize("name", TASKS)
def test_clean_oracle_succeeds(name):
    r = _rollout(name)
    assert r.succ.sum() >= 9, (name, r.succ, r.progress)
    if name in SINGLE_STEP:
        # The oracle's one action completes the task: progress 1.0 after the first step.
        assert (r.succ_step[r.succ] == 1).all()
        assert (r.progress[0] == 1.0).sum() >= 9


# The clutter code is shared by every task: the fast suite checks it on place-red-in-green (the
# CPU-scale HCLM runs' task) and the other two under ``slow`` (each a cluttered scene's compile,
# about 2 min; CI time, session 24).
@pytest.mark.parametrize("name", [n if n == "place-red-in-green" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in TASKS])
def test_cluttered_resets_steps_and_occludes(name):
    c = _cluttered(name)
    clean = _rollout(name)
    for st in (c.first, c.after):
        assert np.isfinite(np.asarray(st.pstate.data.qpos)).all()
        assert np.isfinite(np.asarray(st.obs.height)).all()
        assert not np.asarray(st.info["physics_failed"]).any()
    # The grey cubes are rendered grey and all landed in the workspace.
    seg = np.asarray(c.first.obs.segmentation)
    rgb = np.asarray(c.first.obs.rgb)
    grey = np.round(np.array(C.GREY_RGBA[:3]) * 255)
    on_cube = np.isin(seg, c.task.clutter)
    assert on_cube.any() and (np.abs(rgb[on_cube] - grey) <= 1).all()
    # Occlusion: fewer visible target pixels than the clean version with the same seed.
    vis_clut = _visible_targets(c.task, seg)
    vis_clean = _visible_targets(clean.task, np.asarray(clean.first.obs.segmentation)[:2])
    assert (vis_clut < vis_clean).any(), (vis_clut, vis_clean)
    assert (np.asarray(c.after.steps) == 1).all()
