"""stack-block-pyramid, block-stacking, packing-boxes and their cluttered versions.

Compile budget: one batched env (B = 10) per clean task, whose reset/step also serve the
cluttered comparison's clean side, and one batched env (B = 2) per cluttered task. Progress
tests use constructed poses through the tasks' pure functions (no physics).
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace as ws
from hclm_jax.env.reward import stp_reward
from hclm_jax.env import env as E
from hclm_jax.env import tasks
from hclm_jax.env.tasks import block_stacking, clutter, packing_boxes, stack_block_pyramid as P

CLEAN = ("stack-block-pyramid", "block-stacking", "packing-boxes")
N_EPISODES = 10
N_CLUTTERED = 2
SEED = 0


def _keys(n):
    return jax.random.split(jax.random.PRNGKey(SEED), N_EPISODES)[:n]


def _as_dict(a):
    # OracleAction is a plain dataclass, not a pytree: return its fields.
    return {"p0": a.p0, "p1": a.p1, "rot": a.rot, "valid": a.valid}


class Rollout:
    """A batched env of a task with its jitted oracle."""

    def __init__(self, name, batch):
        self.task = tasks.make(name)
        self.env = E.Env(self.task)
        self.benv = E.BatchedEnv(self.env)
        env = self.env
        self.oracle = jax.jit(jax.vmap(lambda k, s: _as_dict(
            env.task.oracle(k, env.scene, s.pstate, s.fields, s.obs, s.goal))))
        self.state0 = self.benv.reset(_keys(batch))

    def visible_target_pixels(self, state):
        seg = np.asarray(state.obs.segmentation)
        return np.stack([(seg == t).sum(axis=(1, 2)) for t in self.task.targets], 1)  # [B, T]

    def run_oracle(self):
        """Oracle episodes to done or max steps; an invalid oracle action fails the episode.

        Returns (success [B] bool, steps [B] int, the final state)."""
        st = self.state0
        b = st.progress.shape[0]
        success = np.zeros(b, bool)
        finished = np.zeros(b, bool)
        steps = np.zeros(b, int)
        for t in range(self.task.max_steps):
            act = self.oracle(jax.random.split(jax.random.PRNGKey(t), b), st)
            valid = np.asarray(act["valid"])
            finished |= ~valid  # "no visible target": the episode fails
            if finished.all():
                break
            st = self.benv.step(st, E.Action.make(np.full(b, E.PICK_PLACE), act["p0"], act["p1"], act["rot"]))
            done = np.asarray(st.done) & ~finished
            success |= done & np.asarray(st.success)
            steps[done] = t + 1
            finished |= done
            if finished.all():
                break
        return success, steps, st


_ROLLOUTS = {}


def rollout(name):
    if name not in _ROLLOUTS:
        clean = name in CLEAN
        _ROLLOUTS[name] = Rollout(name, N_EPISODES if clean else N_CLUTTERED)
    return _ROLLOUTS[name]


@pytest.fixture(scope="module", autouse=True)
def _free_rollouts():
    yield
    _ROLLOUTS.clear()


# -- episodes -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", CLEAN)
def test_clean_oracle_succeeds(name):
    r = rollout(name)
    st0 = r.state0
    assert st0.obs.rgb.shape == (N_EPISODES, 320, 160, 3) and st0.obs.rgb.dtype == jnp.uint8
    assert st0.obs.height.shape == (N_EPISODES, 320, 160)
    assert not np.asarray(st0.done).any() and (np.asarray(st0.progress) < 0.99).all()
    # Every placed target is visible at reset in the clean version, inside the right half.
    xy = np.asarray(st0.pstate.data.xpos)[:, r.env.scene.ids.body[r.task.targets], :2]
    placed = np.asarray(ws.xy_in_workspace(xy[..., 0], xy[..., 1]))  # the rest is parked
    assert placed.any(axis=1).all() and (xy[..., 1][placed] < 0).all()
    assert (r.visible_target_pixels(st0)[placed] > 0).all()
    success, steps, st = r.run_oracle()
    print(f"{name}: oracle success {success.sum()}/{len(success)}, steps {steps.tolist()}")
    assert success.sum() >= 9, (name, success, steps, np.asarray(st.progress))
    finite = np.isfinite(np.asarray(st.pstate.data.qpos)).all(axis=1)
    # Every world that blew up is flagged. Issue 15: at a 5 ms step one packing-boxes world of
    # the ten blew up after its episode on some machines (9/10 solved); at its 2.5 ms step
    # (session 12) all ten solved and ended finite here, and 1024 fuzzed primitives of both
    # versions never blew up. The allowance of one flagged world stays until CI machines agree.
    assert (finite | np.asarray(st.info["physics_failed"])).all(), (name, finite)
    assert (~finite).sum() <= (1 if name == "packing-boxes" else 0), (name, finite)


def test_packing_boxes_halves_the_physics_step_and_keeps_the_control_step():
    """Issue 15: packing-boxes runs 2.5 ms physics steps (4 per 10 ms control step); the other
    tasks keep 5 ms (2 per control step); ``task.timestep_divisor=1`` restores 5 ms."""
    import dataclasses

    for name, dt, substeps in (("packing-boxes", 0.0025, 4), ("cluttered-packing-boxes", 0.0025, 4),
                               ("block-stacking", 0.005, 2)):
        scene_config, prim = E.physics_settings(tasks.make(name), E.EnvConfig())
        assert (scene_config.timestep, prim.control_substeps) == pytest.approx((dt, substeps)), name
        assert prim.control_dt(scene_config.timestep) == pytest.approx(0.01)
    off = tasks.make("packing-boxes", dataclasses.replace(packing_boxes.default_config(), timestep_divisor=1))
    scene_config, prim = E.physics_settings(off, E.EnvConfig())
    assert (scene_config.timestep, prim.control_substeps) == pytest.approx((0.005, 2))
    env = rollout("packing-boxes").env  # the env the oracle test steps
    assert env.scene.mj_model.opt.timestep == pytest.approx(0.0025)
    assert env.primitive_config.control_substeps == 4 and env.config.primitive.control_substeps == 2
    with pytest.raises(ValueError, match="timestep_divisor"):
        dataclasses.replace(packing_boxes.default_config(), timestep_divisor=0)


@pytest.mark.parametrize("name", CLEAN)
def test_cluttered_version_occludes_targets(name):
    clean = rollout(name)
    r = rollout("cluttered-" + name)
    st = r.state0
    assert st.obs.rgb.shape == (N_CLUTTERED, 320, 160, 3)
    assert np.isfinite(np.asarray(st.obs.height)).all()
    # Same seed, same target layout: the grey cubes cover some of the targets.
    vis_clean = clean.visible_target_pixels(clean.state0)[:N_CLUTTERED]
    vis_clut = r.visible_target_pixels(st)
    assert (vis_clut.sum(1) < vis_clean.sum(1)).all(), (vis_clean, vis_clut)
    grey = np.round(np.array(clutter.GREY_RGBA[:3]) * 255).astype(np.uint8)
    seg = np.asarray(st.obs.segmentation)
    clutter_px = np.isin(seg, r.task.clutter)
    assert clutter_px.any() and (np.asarray(st.obs.rgb)[clutter_px] == grey).all()
    # The oracle acts on what it sees, and a step runs under jit.
    act = r.oracle(jax.random.split(jax.random.PRNGKey(0), N_CLUTTERED), st)
    st2 = r.benv.step(st, E.Action.make(np.full(N_CLUTTERED, E.PICK_PLACE), act["p0"], act["p1"], act["rot"]))
    assert np.isfinite(np.asarray(st2.pstate.data.qpos)).all()
    assert np.asarray(st2.steps).tolist() == [1] * N_CLUTTERED
    assert not np.asarray(st2.info["physics_failed"]).any()
    seg_p0 = seg[np.arange(N_CLUTTERED), np.asarray(act["p0"])[:, 0], np.asarray(act["p0"])[:, 1]]
    valid = np.asarray(act["valid"])
    assert np.isin(seg_p0[valid], r.task.targets).all()  # picks land on a visible target


# -- progress from constructed states --------------------------------------------------------

BASE_XY, BASE_YAW = np.array([0.5, 0.25]), 0.4


def _pyramid():
    task = tasks.make("stack-block-pyramid")
    goal = {"slots": P.slots_world(task.geom, jnp.asarray(BASE_XY, jnp.float32), jnp.float32(BASE_YAW)),
            "yaw": jnp.float32(BASE_YAW)}
    return task, goal


def _poses(goal, on_slots, yaw_offset=0.0):
    """Block centres [6, 3] and yaws: block i on slot j for (i, j) in on_slots, the rest on the
    table in the right half."""
    xyz = np.stack([np.array([0.3 + 0.06 * i, -0.3, 0.02]) for i in range(6)])
    yaw = np.zeros(6)
    slots = np.asarray(goal["slots"])
    for i, j in on_slots:
        xyz[i] = slots[j]
        yaw[i] = BASE_YAW + yaw_offset + (math.pi / 2) * i  # any multiple of 90 deg matches
    return jnp.asarray(xyz, jnp.float32), jnp.asarray(yaw, jnp.float32)


def test_pyramid_bottom_row_gives_one_half():
    task, goal = _pyramid()
    p = lambda on, **kw: float(task.progress_of(*_poses(goal, on, **kw), goal))
    assert p([]) == 0.0
    assert p([(0, 1)]) == pytest.approx(1 / 6)
    assert p([(0, 2), (1, 0), (2, 1)]) == pytest.approx(1 / 2)  # any block of the row in any slot
    assert p([(0, 2), (1, 0), (2, 1), (3, 3)]) == pytest.approx(1 / 2 + 1 / 6)
    assert p([(0, 0), (1, 1), (2, 2), (3, 4), (4, 3)]) == pytest.approx(5 / 6)
    assert p([(0, 0), (1, 1), (2, 2), (3, 3), (4, 4), (5, 5)]) == pytest.approx(1.0)
    # Ravens fixes the rows by colour: the red (top) block on a pad counts for nothing.
    assert p([(5, 0)]) == 0.0
    # 15 degrees of rotation tolerance modulo 90 degrees.
    assert p([(0, 0), (1, 1), (2, 2)], yaw_offset=math.radians(10)) == pytest.approx(1 / 2)
    assert p([(0, 0), (1, 1), (2, 2)], yaw_offset=math.radians(40)) == 0.0


def test_pyramid_middle_block_before_bottom_row_gets_nothing():
    task, goal = _pyramid()
    p = lambda on: float(task.progress_of(*_poses(goal, on), goal))
    two = [(0, 0), (1, 1)]
    assert p(two + [(3, 3)]) == pytest.approx(p(two)) == pytest.approx(1 / 3)
    assert p(two + [(3, 3), (4, 4), (5, 5)]) == pytest.approx(1 / 3)


def test_pyramid_toppled_row_gives_negative_stp_reward():
    task, goal = _pyramid()
    before = task.progress_of(*_poses(goal, [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4)]), goal)
    # Block 1 (bottom middle) knocked off: the middle row no longer counts.
    xyz, yaw = _poses(goal, [(0, 0), (2, 2)])
    xyz = xyz.at[3].set(goal["slots"][3] - jnp.array([0.0, 0.0, 0.04]))  # fell onto the base
    xyz = xyz.at[4].set(goal["slots"][4])
    after = task.progress_of(xyz, yaw, goal)
    assert float(before) == pytest.approx(5 / 6) and float(after) == pytest.approx(1 / 3)
    for is_push in (False, True):
        r = stp_reward(before, after, jnp.bool_(is_push), jnp.bool_(False))
        assert float(r) == pytest.approx(1 / 3 - 5 / 6)
    # And completing a row is a positive step (pick&place success).
    r = stp_reward(jnp.float32(1 / 3), jnp.float32(1 / 2), jnp.bool_(False), jnp.bool_(True))
    assert float(r) == pytest.approx(1.0)


def test_block_stacking_levels_count_bottom_up():
    task = tasks.make("block-stacking")
    slots = P.slots_world(task.geom, jnp.asarray(BASE_XY, jnp.float32), jnp.float32(BASE_YAW))
    goal = {"slots": slots, "yaw": jnp.float32(BASE_YAW)}
    far = np.array([[0.4, -0.3, 0.02], [0.5, -0.3, 0.02], [0.6, -0.3, 0.02]])

    def p(levels, yaw=(0.3, 1.0, -0.7)):
        xyz = far.copy()
        for i, k in levels:
            xyz[i] = np.asarray(slots[k])
        return float(task.progress_of(jnp.asarray(xyz, jnp.float32), jnp.asarray(yaw, jnp.float32), goal))

    assert p([]) == 0.0
    assert p([(2, 0)]) == pytest.approx(1 / 3)
    assert p([(2, 0), (0, 1)]) == pytest.approx(2 / 3)
    assert p([(2, 0), (0, 1), (1, 2)]) == pytest.approx(1.0)  # any order, any yaw
    assert p([(0, 1)]) == 0.0  # a block at level 1 without level 0
    assert p([(0, 0), (1, 2)]) == pytest.approx(1 / 3)


def test_packing_zone_fraction_of_a_box_half_inside():
    zone_xy, zone_yaw, zone_half = jnp.array([0.5, 0.2]), 0.3, jnp.array([0.1, 0.06])
    c, s = math.cos(zone_yaw), math.sin(zone_yaw)
    box_half = jnp.array([[0.03, 0.02], [0.03, 0.02], [0.03, 0.02]])
    # Box 0 centred on the zone's +x edge, aligned: half its points inside. Box 1 well inside,
    # box 2 well outside.
    local = np.array([[0.1, 0.0], [0.0, 0.0], [0.3, 0.0]])
    world = np.asarray(zone_xy) + local @ np.array([[c, -s], [s, c]]).T
    pos = jnp.asarray(np.concatenate([world, np.full((3, 1), 0.025)], 1), jnp.float32)
    mat = jnp.asarray(np.tile(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), (3, 1, 1)), jnp.float32)
    frac = packing_boxes.zone_fractions(pos, mat, box_half, zone_xy, zone_yaw, zone_half, 8)
    np.testing.assert_allclose(np.asarray(frac), [0.5, 1.0, 0.0], atol=1e-6)
    # Area-weighted total: boxes 0 and 1 active, equal areas -> 0.75; a larger inside box weighs more.
    active = jnp.array([True, True, False])
    assert float(packing_boxes.packed_fraction(frac, box_half, active)) == pytest.approx(0.75)
    big = box_half.at[1].set(jnp.array([0.06, 0.04]))
    assert float(packing_boxes.packed_fraction(frac, big, active)) == pytest.approx(0.9)


def test_packing_split_tiles_the_container():
    cfg = packing_boxes.default_config()
    split = jax.jit(lambda k, h: packing_boxes.split_boxes(k, h, cfg))
    for i, half in enumerate([(0.14, 0.14), (0.04, 0.12), (0.015, 0.015)]):
        lo, hi, n = (np.asarray(a) for a in split(jax.random.PRNGKey(i), jnp.array(half)))
        n = int(n)
        assert 1 <= n <= cfg.max_boxes
        lo, hi = lo[:n], hi[:n]
        assert (lo >= -np.array(half) - 1e-6).all() and (hi <= np.array(half) + 1e-6).all()
        assert (hi - lo > cfg.min_box - cfg.split_margin / 2 - 1e-6).all() or n == 1
        for a in range(n):  # disjoint, with the split margin between neighbours
            for b in range(a + 1, n):
                gap = np.maximum(lo[a] - hi[b], lo[b] - hi[a]).max()
                assert gap >= cfg.split_margin - 1e-6
        area = np.prod(hi - lo, axis=1).sum()
        assert area > 0.5 * 4 * half[0] * half[1]
    # A large container fills the pool; a tiny one gives a single box.
    assert int(split(jax.random.PRNGKey(0), jnp.array([0.14, 0.14]))[2]) == cfg.max_boxes
    assert int(split(jax.random.PRNGKey(0), jnp.array([0.015, 0.015]))[2]) == 1


def test_configs_are_fresh_typed_and_checked():
    for name in CLEAN:
        a, b = tasks.default_config(name), tasks.default_config(name)
        assert a == b and a is not b
        assert tasks.make(name).max_steps == {"stack-block-pyramid": 12, "block-stacking": 12,
                                              "packing-boxes": 20}[name]
        assert tasks.make("cluttered-" + name).max_steps == {"stack-block-pyramid": 20,
                                                             "block-stacking": 20,
                                                             "packing-boxes": 30}[name]
    with pytest.raises(ValueError, match="zone_min"):
        packing_boxes.PackingBoxesConfig(zone_min=0.5)
    with pytest.raises(ValueError, match="pos_eps"):
        block_stacking.BlockStackingConfig(pos_eps=0.0)
    with pytest.raises(TypeError, match="StackBlockPyramidConfig"):
        tasks.make("stack-block-pyramid", block_stacking.default_config())
