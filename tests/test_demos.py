"""Seeds, batched rollouts with masking, the demo dataset format and the collect_demos CLI.

One tiny compiled env (one 4 cm block, batch 2, at most 2 steps) serves every rollout test: its
task puts a goal on the table, its oracle picks the block at its visible centre and places it on
the goal, and each episode draws a "mode" that a test policy wrapped around the oracle obeys:
0 = oracle at once (success in 1 step), 1 = a pick on bare table first (success in 2 steps),
2 = refuse to act (invalid: failure after 0 steps).
"""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace as ws
from hclm_jax.env import env as E
from hclm_jax.env.task import BlocksTask, OracleAction
from hclm_jax.training import demos, rollout
from hclm_jax.training import seeds as S


def _goal_and_mode(key):
    k_goal, k_mode = jax.random.split(key)
    xy = jax.random.uniform(k_goal, (2,), minval=jnp.array([0.35, -0.35]), maxval=jnp.array([0.65, 0.35]))
    return xy, jax.random.randint(k_mode, (), 0, 3)


class _GoalTask(BlocksTask):
    """One block; progress 1 once block 0 is within 1 cm (xy) of the goal.

    A static pad, always parked, is the pool's last object: ``suction.touching_objects`` maps a
    cup-table contact to object index -1, which JAX wraps to the last object, so with a free
    block last a pick on bare table would grab it (reported); a static last object is ignored.
    """

    def __init__(self):
        super().__init__(n_blocks=1, max_steps=2)
        self.pool = (("block", 1), ("stacking_base", 1))
        self.name = "test-goal"

    def init(self, key, scene, fields):
        k_lay, k_goal = jax.random.split(key)
        lay, fields, _ = super().init(k_lay, scene, fields)
        xy, mode = _goal_and_mode(k_goal)
        return lay, fields, {"xy": xy, "mode": mode}

    def progress(self, scene, pstate, fields, goal):
        xy = pstate.data.xpos[scene.ids.body[0], :2]
        return (jnp.linalg.norm(xy - goal["xy"]) < 0.01).astype(jnp.float32)

    def oracle(self, key, scene, pstate, fields, obs, goal):
        mask = obs.segmentation == 0
        n = mask.sum()
        u = jnp.arange(ws.HEIGHT)[:, None] * mask
        v = jnp.arange(ws.WIDTH)[None, :] * mask
        p0 = jnp.round(jnp.stack([u.sum(), v.sum()]) / jnp.maximum(n, 1)).astype(jnp.int32)
        gu, gv = ws.xy_to_pixel(goal["xy"][0], goal["xy"][1])
        return OracleAction(p0=p0, p1=jnp.stack([gu, gv]), rot=jnp.int32(0), valid=n > 0)


def _mode(seed: int) -> int:
    reset_key, _ = rollout.episode_keys([seed])
    return int(_goal_and_mode(jax.random.split(reset_key[0])[1])[1])


def _mode_policy(env):
    oracle = rollout.oracle_policy(env)

    def policy(key, state):
        a, valid = oracle(key, state)
        first = state.steps == 0
        p0 = jnp.where((state.goal["mode"] == 1) & first, jnp.array([4, 4], jnp.int32), a.p0)
        return a.replace(p0=p0), valid & ~((state.goal["mode"] == 2) & first)

    return policy


@pytest.fixture(scope="module")
def run():
    """Seeds of modes 0, 1, 2 run at batch 2 (the second batch padded), recorded."""
    by_mode = {}
    for s in S.train_seeds(60):
        by_mode.setdefault(_mode(int(s)), int(s))
    seeds = [by_mode[0], by_mode[1], by_mode[2]]
    env = E.Env(_GoalTask())
    policy = _mode_policy(env)
    res = rollout.run_episodes(env, policy, seeds, batch_size=2, record=True)
    return env, seeds, res, policy


# -- seeds ---------------------------------------------------------------------------------------

def test_seed_sets_are_disjoint_and_keyed_per_seed():
    tr, va, te = S.train_seeds(1000), S.validation_seeds(1000), S.test_seeds(1000)
    assert (tr % 2 == 0).all() and (te % 2 == 1).all() and (va % 2 == 1).all()
    assert len(set(tr) | set(va) | set(te)) == 3000
    assert {S.split_of(s) for s in tr} == {"train"} and {S.split_of(s) for s in va} == {"validation"}
    assert {S.split_of(s) for s in te} == {"test"}
    assert S.train_seeds(3, start=5).tolist() == [10, 12, 14]
    assert S.test_seeds(2).tolist() == [1, 3] and S.validation_seeds(2).tolist() == [1_000_001, 1_000_003]
    with pytest.raises(ValueError, match="disjoint"):
        S.test_seeds(2, start=S.TEST_CAPACITY - 1)  # would reach the validation range
    k = S.keys([0, 7, 2**31 - 1])
    assert k.shape == (3, 2)
    for s, row in zip([0, 7, 2**31 - 1], np.asarray(k)):
        np.testing.assert_array_equal(row, np.asarray(jax.random.PRNGKey(s)))


# -- rollout -------------------------------------------------------------------------------------

def test_rollout_masks_finished_envs_and_counts_success(run):
    _, seeds, res, _ = run
    assert res.seeds.tolist() == seeds
    assert res.success.tolist() == [True, True, False]
    # Mode 0 succeeded at step 1 while its batch-mate ran a second step: masked, it kept its
    # final state (its step counter stayed 1). Mode 2 refused at once: never stepped.
    assert res.length.tolist() == [1, 2, 0]
    np.testing.assert_array_equal(res.final_progress, [1.0, 1.0, 0.0])
    assert res.ended_invalid.tolist() == [False, False, True]
    assert res.env_steps == 3
    assert [e.length for e in res.episodes] == [1, 2, 0]
    assert [e.rgb.shape[0] for e in res.episodes] == [1, 2, 0]
    e0, e1, e2 = res.episodes
    assert e0.rgb.dtype == np.uint8 and e0.rgb.shape[1:] == (320, 160, 3)
    assert e0.height.dtype == np.float16 and e0.height.shape[1:] == (320, 160)
    np.testing.assert_array_equal(e0.progress, [1.0])
    np.testing.assert_array_equal(e0.reward, [1.0])  # STP: pick&place that raised progress
    np.testing.assert_array_equal(e1.progress, [0.0, 1.0])
    np.testing.assert_array_equal(e1.reward, [0.0, 1.0])
    assert e1.p0[0].tolist() == [4, 4] and e1.done.tolist() == [False, True]
    assert (e0.primitive == E.PICK_PLACE).all()
    # The first observation shows the block at the pick pixel.
    assert e0.height[0][tuple(e0.p0[0])] > 0.03


def test_episode_depends_on_its_seed_only(run):
    """The mode-1 episode again, now with a padding copy as batch-mate (and through the
    ``params`` form of a policy): bitwise the same."""
    env, seeds, res, policy = run
    again = rollout.run_episodes(env, lambda params, key, state: policy(key, state), [seeds[1]],
                                 batch_size=2, record=True, params={"unused": jnp.zeros(3)})
    a, b = again.episodes[0], res.episodes[1]
    for k in ("rgb", "height", "p0", "p1", "rot", "reward", "progress"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def test_collect_demos_keeps_successes_and_stops_at_the_cap(run):
    env = run[0]
    got = demos.collect_demos(env, 3, batch_size=2, max_attempts=6)
    assert got.complete and got.attempts == 4 and got.successes == 4
    assert [e.seed for e in got.episodes] == [0, 2, 4] and all(e.success for e in got.episodes)
    # No step allowed: nothing succeeds, and collection stops at max_attempts.
    capped = demos.collect_demos(env, 2, batch_size=2, max_attempts=3, max_steps=0)
    assert not capped.complete and capped.attempts == 3 and capped.episodes == []


# -- dataset format ------------------------------------------------------------------------------

def _write(run, path, **kw):
    env, _, res, _ = run
    return demos.write_dataset(path, "test-goal", {"n_blocks": 1, "pos_eps": 0.01},
                               [e for e in res.episodes if e.success], **kw)


def test_demos_written_and_read_back_equal(run, tmp_path):
    _, _, res, _ = run
    kept = [e for e in res.episodes if e.success]
    path = _write(run, tmp_path / "ds")
    ds = demos.open_dataset(path, expect_task="test-goal")
    assert len(ds) == 2
    m = ds.meta
    assert m["format"] == "hclm-demos" and m["format_version"] == 1 and m["success_only"] is True
    assert m["task"] == "test-goal" and m["task_config"] == {"n_blocks": 1, "pos_eps": 0.01}
    assert m["seeds"] == [e.seed for e in kept] and m["n_episodes"] == 2
    assert m["image_shape"] == [320, 160] and m["created_utc"].endswith("Z")
    for i, e in enumerate(kept):
        d = ds.episode(i)
        for k in demos.EPISODE_FIELDS:
            assert d[k].dtype == getattr(e, k).dtype, k
            np.testing.assert_array_equal(d[k], getattr(e, k), err_msg=k)
        assert d["seed"].dtype == np.int64 and int(d["seed"]) == e.seed
    tr = ds.transitions()
    assert tr["rgb"].shape == (3, 320, 160, 3) and tr["height"].dtype == np.float16
    assert tr["episode"].tolist() == [0, 1, 1] and tr["step"].tolist() == [0, 0, 1]
    np.testing.assert_array_equal(tr["p0"][2], kept[1].p0[1])
    np.testing.assert_array_equal(tr["rgb"][1], kept[1].rgb[0])


def test_refuses_to_overwrite_unless_told(run, tmp_path):
    path = _write(run, tmp_path / "ds")
    before = (path / "meta.json").read_text()
    with pytest.raises(FileExistsError, match="overwrite"):
        _write(run, path)
    assert (path / "meta.json").read_text() == before
    _write(run, path, overwrite=True)
    assert len(demos.open_dataset(path)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temp or old copies left


def test_killed_write_leaves_no_dataset(run, tmp_path):
    _, _, res, _ = run

    def episodes():
        yield res.episodes[0]
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        demos.write_dataset(tmp_path / "ds", "test-goal", None, episodes())
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(demos.DatasetError, match="no such dataset"):
        demos.open_dataset(tmp_path / "ds")


def test_corrupt_episode_file_is_named(run, tmp_path):
    path = _write(run, tmp_path / "ds")
    f = path / "episodes" / "000001.npz"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    ds = demos.open_dataset(path)
    ds.episode(0)
    with pytest.raises(demos.DatasetError, match=r"episodes/000001\.npz.*corrupt or truncated"):
        ds.episode(1)
    with pytest.raises(demos.DatasetError, match="000001.npz"):
        ds.transitions()
    f.unlink()
    with pytest.raises(demos.DatasetError, match="missing, first episodes/000001.npz"):
        demos.open_dataset(path)


def test_wrong_dtype_or_shape_is_named(run, tmp_path):
    path = _write(run, tmp_path / "ds")
    f = path / "episodes" / "000000.npz"
    with np.load(f) as z:
        d = dict(z)
    d["height"] = d["height"].astype(np.float32)
    np.savez(f, **d)
    with pytest.raises(demos.DatasetError, match=r"000000\.npz: height is float32 .* expected float16"):
        demos.open_dataset(path).episode(0)


def test_meta_errors_are_clear(run, tmp_path):
    path = _write(run, tmp_path / "ds")
    mf = path / "meta.json"
    meta = json.loads(mf.read_text())
    with pytest.raises(demos.DatasetError, match="of task 'test-goal', expected 'block-insertion'"):
        demos.open_dataset(path, expect_task="block-insertion")
    mf.write_text(json.dumps({**meta, "format_version": 2}))
    with pytest.raises(demos.DatasetError, match="format_version is 2.*expected version 1"):
        demos.open_dataset(path)
    mf.write_text(json.dumps({**meta, "format": "ravens"}))
    with pytest.raises(demos.DatasetError, match="format is 'ravens', expected 'hclm-demos'"):
        demos.open_dataset(path)
    mf.write_text("{truncated")
    with pytest.raises(demos.DatasetError, match="unreadable"):
        demos.open_dataset(path)
    mf.unlink()
    with pytest.raises(demos.DatasetError, match="meta.json: missing"):
        demos.open_dataset(path)


# -- CLI (argument errors only: nothing is compiled) ---------------------------------------------

def test_cli_rejects_unknown_task_and_existing_output(tmp_path, capsys):
    from experiments import collect_demos

    with pytest.raises(SystemExit) as exc:
        collect_demos.main(["--task", "no-such-task", "--episodes", "1", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown task 'no-such-task'" in err and "block-insertion" in err and "cluttered-packing-boxes" in err
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "meta.json").write_text("{}")
    with pytest.raises(SystemExit) as exc:
        collect_demos.main(["--task", "block-insertion", "--episodes", "1", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "--overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        collect_demos.main(["--task", "block-insertion", "--episodes", "0", "--out", str(tmp_path / "y")])
    assert exc.value.code == 2
