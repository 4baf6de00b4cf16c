"""HCLM's hierarchical training loop (issue 5 items 4-6): replay items keep their dtypes, DLAN
pixels map back to heightmap pixels, the small preset runs end to end (checkpoints, metrics.jsonl,
results.json) with the task oracle as the frozen pick&place option ("oracle options"), and a
resumed run continues from its checkpoint.

The end-to-end run uses a test-defined two-block task (``TinyPlaceTask``: progress + oracle) so
that the MJX compile stays small; ``HCLM_TEST_TASK=cluttered-block-insertion`` runs the same tests
on the real cluttered task (slower compile).
"""
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace as ws
from hclm_jax.env.task import BlocksTask, OracleAction
from hclm_jax.networks.dlan import DLAN
from hclm_jax.training import checkpoints, hrl_train, metrics

GOAL_XY = (0.5, 0.3)


class TinyPlaceTask(BlocksTask):
    """Two loose blocks; progress 1 once block 0 lies within 3 cm of ``GOAL_XY``. The oracle picks
    block 0 at its centre pixel and places it on the goal (privileged state)."""

    def __init__(self):
        super().__init__(n_blocks=2, n_active=2, max_steps=3)
        self.name = "tiny-place"

    def _xy(self, scene, pstate):
        obj = np.nonzero(scene.ids.free)[0][0]
        return pstate.data.xpos[scene.ids.body[obj], :2]

    def progress(self, scene, pstate, fields, goal):
        d = jnp.linalg.norm(self._xy(scene, pstate) - jnp.asarray(GOAL_XY))
        return (d < 0.03).astype(jnp.float32)

    def oracle(self, key, scene, pstate, fields, obs, goal):
        xy = self._xy(scene, pstate)
        u, v = ws.xy_to_pixel(xy[0], xy[1])
        gu, gv = ws.xy_to_pixel(*GOAL_XY)
        p0 = jnp.clip(jnp.stack([u, v]), 0, jnp.array([ws.HEIGHT - 1, ws.WIDTH - 1]))
        return OracleAction(p0=p0, p1=jnp.stack([gu, gv]).astype(jnp.int32),
                            rot=jnp.int32(0), valid=jnp.bool_(True))


_TASK = TinyPlaceTask()


def _task():
    """One task object for every run of this file, so the runs share compiled programs."""
    return os.environ.get("HCLM_TEST_TASK") or _TASK


def _config(epochs=1):
    """The small preset with 2-episode phases; acting runs the oracle option and the push maps
    only on the worlds that use them (``act_chunk=1``, the cpu preset's), so that the runs of
    this file take that path end to end."""
    cfg = hrl_train.preset_config("small", progress=False)
    return hrl_train.with_hrl(cfg, epochs=epochs, episodes_per_epoch=2, validation_episodes=2,
                              test_episodes=2, act_chunk=1)


def numpy_variables(config, seed=0):
    """Glorot-uniform kernels, zero biases, by NumPy (``DLAN.init`` is slow to compile here)."""
    rng = np.random.default_rng(seed)
    x = jnp.zeros((1, *config.train.dlan.image_shape, 6), jnp.float32)
    shapes = jax.eval_shape(DLAN(config.train.dlan).init, jax.random.PRNGKey(0), x)

    def leaf(path, s):
        if "kernel" in jax.tree_util.keystr(path):
            fan = int(np.prod(s.shape[:-2])) * (s.shape[-2] + s.shape[-1])
            lim = np.sqrt(6.0 / fan)
            return jnp.asarray(rng.uniform(-lim, lim, size=s.shape), s.dtype)
        return jnp.zeros(s.shape, s.dtype)

    return jax.tree_util.tree_map_with_path(leaf, shapes)


# -- cheap unit tests ----------------------------------------------------------------------------

def test_updates_at_spreads_a_fractional_rate_evenly():
    """``hrl_config.updates_at``: floor(T r) updates after T steps for r = rate x worlds, as
    evenly spread as whole updates allow; a whole r is r at every step (the integer schedule)."""
    from hclm_jax.algorithms.hrl_config import HRLConfig, updates_at

    assert [updates_at(t, 2, 1) for t in range(4)] == [2, 2, 2, 2]
    assert [updates_at(t, 1, 64) for t in range(3)] == [64, 64, 64]
    assert [updates_at(t, 0.4, 1) for t in range(10)] == [0, 0, 1, 0, 1, 0, 0, 1, 0, 1]
    for rate, exact_rate, worlds in ((0.4, (2, 5), 64), (1 / 3, (1, 3), 1), (0.25, (1, 4), 2),
                                     (0.7, (7, 10), 3)):
        done = np.cumsum([updates_at(t, rate, worlds) for t in range(200)])
        p, q = exact_rate
        assert list(done) == [(t + 1) * p * worlds // q for t in range(200)], (rate, worlds)
    assert HRLConfig(updates_per_step=0.4).updates_per_step == 0.4
    for bad in (0, -1, float("nan"), True):
        with pytest.raises(ValueError, match="HRLConfig.updates_per_step must be a finite number"):
            HRLConfig(updates_per_step=bad)


def test_default_preset_updates_fewer_on_the_long_horizon_tasks():
    """The default preset's ``updates_per_step`` is 0.11 on the three long-horizon tasks, clean
    or cluttered, so that their protocol fits one GPU lease, and HRLConfig's 1 elsewhere; the
    cpu and small presets keep their own on every task; ``experiments.train`` builds it from
    ``--task`` and ``--set`` still wins; an unknown task is refused."""
    from experiments import train
    from hclm_jax.training import hclm_config

    long = hclm_config.LONG_HORIZON_UPDATES_PER_STEP
    assert long == 0.11
    for task in ("cluttered-stack-block-pyramid", "cluttered-block-stacking",
                 "cluttered-packing-boxes", "block-stacking"):
        assert hrl_train.preset_config("default", task=task).hrl.updates_per_step == long
        assert hrl_train.preset_config("cpu", task=task).hrl.updates_per_step == 2
        assert hrl_train.preset_config("small", task=task).hrl.updates_per_step == 1
    for task in ("cluttered-block-insertion", "cluttered-place-red-in-green",
                 "cluttered-align-box-corner", None):
        assert hrl_train.preset_config("default", task=task).hrl.updates_per_step == 1
    with pytest.raises(ValueError, match="unknown task 'block-jenga'"):
        hrl_train.preset_config("default", task="block-jenga")
    base = ["--task", "cluttered-block-stacking", "--preset", "default", "--options", "oracle"]
    assert train._hrl_config(train.parse_args(base), None).hrl.updates_per_step == long
    assert train._hrl_config(train.parse_args(
        base + ["--set", "train.hrl.updates_per_step=1"]), None).hrl.updates_per_step == 1
    # only the update rate differs, and only where the task is long
    short = hrl_train.preset_config("default", task="cluttered-block-insertion")
    stacking = hrl_train.preset_config("default", task="cluttered-block-stacking")
    assert hrl_train.with_hrl(stacking, updates_per_step=1) == short


def test_config_checks():
    cfg = hrl_train.preset_config("small")
    assert cfg.obs_stride == 4 and cfg.train.dlan.image_shape == (80, 40)
    default = hrl_train.preset_config("default")
    assert default.obs_stride == 1 and default.hrl.validation_episodes == 100
    assert default.hrl.test_episodes == 100 and default.num_envs == 100
    with pytest.raises(ValueError, match="image_shape"):
        hrl_train.HCLMConfig(train=cfg.train, obs_stride=2)
    with pytest.raises(ValueError, match="unknown preset"):
        hrl_train.preset_config("huge")
    # The budget is not part of what a resume must agree with, nor how the update computes.
    assert hrl_train.with_hrl(cfg, epochs=7).checkpoint_config() == cfg.checkpoint_config()
    # needed (chunk 4): the fastest update measured on an H200; batch on the CPU presets
    assert (default.hrl.push_maps, default.hrl.update_chunk) == ("needed", 4)
    assert cfg.hrl.push_maps == hrl_train.preset_config("cpu").hrl.push_maps == "batch"
    assert (hrl_train.with_hrl(cfg, push_maps="push-transitions").checkpoint_config()
            == hrl_train.with_hrl(cfg, push_maps="needed", update_chunk=1).checkpoint_config()
            == cfg.checkpoint_config())
    with pytest.raises(ValueError, match="push_maps"):
        hrl_train.with_hrl(cfg, push_maps="some")
    assert (default.hrl.act_chunk, hrl_train.preset_config("cpu").hrl.act_chunk,
            cfg.hrl.act_chunk) == (8, 1, 0)
    assert hrl_train.with_hrl(cfg, act_chunk=3).checkpoint_config() == cfg.checkpoint_config()
    with pytest.raises(ValueError, match="act_chunk"):
        hrl_train.with_hrl(cfg, act_chunk=-1)


def test_methods_and_ablation_names():
    from hclm_jax.algorithms.hrl_config import TPG_CONFIG

    cfg = hrl_train.preset_config("small")
    assert hrl_train.method_name(cfg) == "hclm"
    demo = hrl_train.as_method(cfg, "romannet-demo")
    assert hrl_train.method_name(demo) == "romannet-demo"
    assert demo.train.dlan.push_network == "grconvnet" and demo.hrl.seq == TPG_CONFIG
    assert demo.hrl.high_level == "alternating" and not demo.hrl.learns_high_level
    assert hrl_train.method_name(demo, "bc transporter runs/x") == "romannet-demo-original-transporter"
    assert hrl_train.as_method(cfg, "hclm") is cfg
    with pytest.raises(ValueError, match="romannet-demo"):
        hrl_train.as_method(cfg, "romannet")
    for name, want in (("no-hierarchy", "hclm-no-hierarchy"), ("no-tsus", "hclm-no-tsus"),
                       ("no-seq", "hclm-no-seq"), ("alternating", "hclm-alternating")):
        assert hrl_train.method_name(hrl_train.with_hrl(cfg, **hrl_train.ABLATIONS[name])) == want


def test_task_settings_go_to_the_task_and_the_checkpoint():
    from hclm_jax import overrides

    task = "cluttered-place-red-in-green"
    cfg = hrl_train.preset_config("small")
    assert cfg.task_settings == () and "task_settings" not in cfg.checkpoint_config()
    set_ = hrl_train.with_settings(cfg, ["task.clutter.layout=pile", "seed=3"], task)
    assert set_.task_settings == ("task.clutter.layout=pile",) and set_.seed == 3
    assert set_.checkpoint_config()["task_settings"] == ["task.clutter.layout=pile"]
    assert checkpoints.from_jsonable(hrl_train.HCLMConfig, checkpoints.to_jsonable(set_)) == set_
    clutter = hrl_train.task_config(task, set_, n_additional=12).clutter
    assert clutter.layout == "pile" and clutter.n_additional == 12
    assert hrl_train.task_config(task, cfg).clutter.layout == "column"
    last = hrl_train.task_config(task, set_, 12, ["task.clutter.n_additional=8"]).clutter
    assert last.layout == "pile" and last.n_additional == 8  # extra settings come last
    with pytest.raises(ValueError, match="cluttered tasks only"):
        hrl_train.task_config("place-red-in-green", cfg, n_additional=8)
    for bad, match in ((["task.clutter.layout=heap"], "layout"), (["task.nope=1"], "task.nope")):
        with pytest.raises(overrides.OverrideError, match=match):
            hrl_train.with_settings(cfg, bad, task)
    with pytest.raises(ValueError, match="task_settings"):
        hrl_train.HCLMConfig(train=cfg.train, obs_stride=4, task_settings=("clutter.layout=pile",))


class _Built(Exception):
    """Raised by a stand-in ``_runtime_for``: the task a run or an evaluation would build."""


def _capture_task(*args, **_):
    raise _Built(args[0])


def test_named_task_is_built_with_the_settings(tmp_path, monkeypatch):
    """run_hclm builds a named task from ``task_settings``, evaluate_run rebuilds it from the
    saved config with ``n_additional`` on top, and a Task object with settings is refused.
    (No episode runs: the runtime is replaced by one that reports the task it was given.)"""
    from hclm_jax.training import hrl_eval

    task = "cluttered-place-red-in-green"
    cfg = hrl_train.with_settings(_config(), ["task.clutter.layout=pile"], task)
    monkeypatch.setattr(hrl_train, "_runtime_for", _capture_task)
    with pytest.raises(_Built) as built:
        hrl_train.run_hclm(task, cfg, tmp_path / "run", pick_place_policy="oracle")
    trained = built.value.args[0]
    assert trained.name == task and trained.config.clutter.layout == "pile"
    assert trained.config.clutter.n_additional == hrl_train.task_config(task, _config()).clutter.n_additional
    with pytest.raises(ValueError, match="task_settings"):
        hrl_train.run_hclm(_TASK, cfg, tmp_path / "run2", pick_place_policy="oracle")
    monkeypatch.setattr(hrl_eval, "load_run", lambda run_dir, name, step: (
        None, cfg, {"step": 1}, name or task, "oracle", "oracle"))
    monkeypatch.setattr(hrl_eval, "_runtime_for", _capture_task)
    with pytest.raises(_Built) as built:
        hrl_train.evaluate_run(tmp_path / "run", n_additional=14)
    tested = built.value.args[0].config.clutter
    assert tested.layout == "pile" and tested.n_additional == 14
    # experiments.evaluate --set task.*: after the run's settings and --n-additional
    with pytest.raises(_Built) as built:
        hrl_train.evaluate_run(tmp_path / "run", n_additional=14, task_settings=[
            "task.clutter.cover_prob=1.0", "task.clutter.n_additional=10"])
    tested = built.value.args[0].config.clutter
    assert (tested.layout, tested.cover_prob, tested.n_additional) == ("pile", 1.0, 10)


def test_missing_option_says_how_to_train_it(tmp_path):
    with pytest.raises(ValueError, match="--task block-insertion --method two-stream"):
        hrl_train.run_hclm("cluttered-block-insertion", _config(), tmp_path / "run")


def test_dlan_view_and_pixels():
    rgb = np.arange(320 * 160 * 3, dtype=np.uint32).reshape(320, 160, 3).astype(np.uint8)
    height = np.linspace(0, 0.2, 320 * 160, dtype=np.float32).reshape(320, 160)
    r, h = hrl_train.dlan_view(jnp.asarray(rgb), jnp.asarray(height), 4)
    assert r.dtype == jnp.uint8 and h.dtype == jnp.float16
    assert r.shape == (80, 40, 3) and h.shape == (80, 40)
    p = hrl_train.dlan_to_env_pixel(jnp.array([[0, 0], [5, 7], [79, 39]]), 4)
    np.testing.assert_array_equal(p, [[2, 2], [22, 30], [318, 158]])
    # DLAN pixel (5, 7) shows heightmap pixel (22, 30).
    np.testing.assert_array_equal(r[5, 7], rgb[22, 30])


def test_replay_keeps_dtypes():
    cfg = _config()
    buf = hrl_train.make_buffer(cfg)
    spec = hrl_train.transition_spec(cfg)
    items = {k: jnp.ones((3, *s.shape), s.dtype) for k, s in spec.items()}
    items["height_t"] = jnp.full((3, 80, 40), 0.0123, jnp.float16)
    st = buf.add(buf.init(), items)
    sample = buf.sample(st, jax.random.PRNGKey(0))
    for k, s in spec.items():
        assert st.storage[k].dtype == s.dtype, k
        assert sample.items[k].dtype == s.dtype, k
    assert spec["rgb_tm1"].dtype == jnp.uint8 and spec["height_tm1"].dtype == jnp.float16
    assert float(sample.items["height_t"][0, 0, 0]) == float(np.float16(0.0123))
    batch = hrl_train.to_batch(sample.items, sample.weights)
    assert batch.obs_tm1.shape == (2, 80, 40, 6) and batch.obs_tm1.dtype == jnp.float32


# -- end to end (one compile of env, policy and update, shared by the two tests) -----------------

@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    cfg = _config(epochs=1)
    run_dir = tmp_path_factory.mktemp("hclm") / "run"
    seen = []
    res = hrl_train.run_hclm(_task(), cfg, run_dir, pick_place_policy="oracle",
                             init_variables=numpy_variables(cfg),
                             epoch_callback=lambda e, s: seen.append(e))
    return cfg, run_dir, res, seen


def test_small_preset_end_to_end(first_run):
    cfg, run_dir, res, seen = first_run
    assert seen == [0]
    assert (run_dir / "results.json").exists()
    on_disk = json.loads((run_dir / "results.json").read_text())
    assert on_disk["test_episodes"] == 2 and len(on_disk["test_seeds"]) == 2
    assert all(s % 2 == 1 for s in on_disk["test_seeds"])  # test seeds are odd
    assert 0.0 <= on_disk["test_success_rate"] <= 1.0
    assert 1.0 <= on_disk["test_mean_episode_length"] <= 8
    assert on_disk["pick_place_option"].startswith("oracle")
    assert on_disk["clip_weights_used"] is False and on_disk["best_epoch"] == 1
    assert on_disk["epochs"] == 1 and on_disk["resumed_from_epoch"] is None
    assert on_disk["stopped_by_time_budget"] is False
    assert on_disk["config"]["num_envs"] == 2
    recs = metrics.read_metrics(run_dir)
    train = [r for r in recs if "train/episodes" in r]
    assert len(train) == 1 and train[0]["epoch"] == 1
    r = train[0]
    assert r["train/episodes"] >= 2 and r["train/env_steps"] >= 2
    assert r["train/push_count"] + r["train/pick_place_count"] >= 1
    assert r["train/updates"] > 0 and np.isfinite(r["train/loss"])
    assert 0.0 <= r["eval/success_rate"] <= 1.0 and r["eval/episodes"] == 2
    assert r["train/physics_failures"] >= 0 and r["train/env_steps_per_s"] > 0
    assert any("test/success_rate" in x for x in recs)
    mgr = checkpoints.CheckpointManager(run_dir / "checkpoints", None)
    assert mgr.steps() == [1]


@pytest.mark.slow
def test_evaluate_run_at_another_batch_size_plays_the_same_episodes(first_run):
    """One world at a time (``batch_size``, experiments.evaluate --batch-size) plays the same
    greedy episodes as the run's two (slow: a second compile of the env and policy)."""
    cfg, run_dir, _, _ = first_run
    two = hrl_train.evaluate_run(run_dir, _task(), episodes=2)
    one = hrl_train.evaluate_run(run_dir, _task(), episodes=2, batch_size=1)
    assert (one["batch_size"], two["batch_size"]) == (1, cfg.num_envs)
    assert (one["success"], one["length"]) == (two["success"], two["length"])


def test_a_fractional_update_rate_spreads_the_updates(first_run, tmp_path):
    """``updates_per_step`` 0.25 at 2 worlds: one update every second batched env step
    (``updates_at``), so floor(T / 2) after T steps, where the first run's rate of 1 did one
    per world-step; the rate is not part of the compiled programs, which the runs share."""
    from hclm_jax.training import hrl_runtime

    cfg, _, first, _ = first_run
    assert first["updates"] == first["env_steps"]  # 1 per world-step (min_size 2 = 2 worlds)
    slow = hrl_train.with_hrl(cfg, updates_per_step=0.25)
    assert hrl_runtime.static_train_config(slow) == hrl_runtime.static_train_config(cfg)
    res = hrl_train.run_hclm(_task(), slow, tmp_path / "run", pick_place_policy="oracle",
                             init_variables=numpy_variables(cfg))
    steps = res["env_steps"] // cfg.num_envs
    assert res["updates"] == steps // 2 and res["updates"] >= 1
    train = [r for r in metrics.read_metrics(tmp_path / "run") if "train/episodes" in r]
    assert train[0]["train/updates"] == res["updates"] and np.isfinite(train[0]["train/loss"])


def test_an_epoch_ends_the_runs_share_of_episodes():
    """``hrl_loop.epoch_quota``: epoch n ends when the run has ended (n + 1) x per-epoch
    episodes, so a batched step that ends several at once lends its surplus to the next epoch
    (the H200 run of session 32 ended 2607 training episodes in 20 epochs of 100 at 100 worlds without
    it); one world ends exactly the per-epoch count; every epoch ends at least one."""
    from hclm_jax.training import hrl_loop

    many = dataclasses.replace(hrl_train.preset_config("default"), num_envs=100)
    assert many.hrl.episodes_per_epoch == 100
    assert hrl_loop.epoch_quota(many, 0, 0) == (100, 0)  # nothing started yet
    # epoch 0 ended 147 episodes: 100 running + 147 refilled = 247 started
    assert hrl_loop.epoch_quota(many, 1, 247) == (53, 47)
    assert hrl_loop.epoch_quota(many, 1, 200) == (100, 0)
    assert hrl_loop.epoch_quota(many, 1, 400) == (1, 200)  # at least one episode
    one = dataclasses.replace(many, num_envs=1)
    for n in range(4):
        assert hrl_loop.epoch_quota(one, n, n * 100 + 1) == (100, 0)


def test_resume_continues_from_checkpoint(first_run):
    cfg, run_dir, _, _ = first_run
    saved, _, meta = hrl_train.load_train_state(run_dir, "latest")
    assert meta["step"] == 1
    seen = []
    # A 3-epoch run with a time budget already spent after its first epoch: it stops after
    # epoch 2 (the budget is not part of what a resume must agree with).
    budgeted = dataclasses.replace(hrl_train.with_hrl(cfg, epochs=3), time_budget_s=1e-6)
    res = hrl_train.run_hclm(_task(), budgeted, run_dir,
                             pick_place_policy="oracle", resume=True,
                             epoch_callback=lambda e, s: seen.append((e, s)))
    assert [e for e, _ in seen] == [1]  # the epoch counter continues
    jax.tree_util.tree_map(np.testing.assert_array_equal, seen[0][1].params, saved.params)
    jax.tree_util.tree_map(np.testing.assert_array_equal, seen[0][1].opt_state, saved.opt_state)
    assert int(seen[0][1].step) == int(saved.step)
    assert res["resumed_from_epoch"] == 1 and res["epochs"] == 2
    assert res["stopped_by_time_budget"] is True
    train = [r for r in metrics.read_metrics(run_dir) if "train/episodes" in r]
    assert [r["epoch"] for r in train] == [1, 2]
    # the epochs' boundaries follow the run's ended episodes (hrl_loop.epoch_quota), across
    # the resume too: 2 epochs end 2 x per epoch episodes and at most num_envs - 1 more
    per = cfg.hrl.episodes_per_epoch
    assert 2 * per <= sum(r["train/episodes"] for r in train) <= 2 * per + cfg.num_envs - 1
    mgr = checkpoints.CheckpointManager(run_dir / "checkpoints", None)
    assert mgr.latest_step() == 2
    # Without resume, nothing is overwritten.
    with pytest.raises(FileExistsError, match="results.json"):
        hrl_train.run_hclm(_task(), cfg, run_dir, pick_place_policy="oracle")


def _untimed(record: dict) -> dict:
    return {k: v for k, v in record.items()
            if not k.endswith(("wall_s", "wall_time", "_per_s", "wall_time_s", "timings"))}


def test_a_stopped_run_resumes_to_the_unbroken_run(tmp_path):
    """Issue 15 item 5 (tests/test_kill_resume.py kills CLI runs): the newest checkpoint carries
    the replay, the worlds in mid-episode and their episode sums, so a 2-epoch run stopped after
    epoch 1 (nothing reaches the disk during an epoch: a stop at the start of epoch 2 stands for
    a kill anywhere in it) resumes to the unbroken run's results, records and weights."""
    import signal

    from hclm_jax.training import interrupts

    cfg = _config(epochs=2)
    unbroken = tmp_path / "unbroken"
    want = hrl_train.run_hclm(_task(), cfg, unbroken, pick_place_policy="oracle",
                              init_variables=numpy_variables(cfg))

    def stop_before_epoch_2(epoch, _):
        if epoch == 1:
            raise interrupts.Stopped(signal.SIGTERM)

    run_dir = tmp_path / "stopped"
    with pytest.raises(interrupts.Stopped):
        hrl_train.run_hclm(_task(), cfg, run_dir, pick_place_policy="oracle",
                           init_variables=numpy_variables(cfg), epoch_callback=stop_before_epoch_2)
    mgr = checkpoints.CheckpointManager(run_dir / "checkpoints", None)
    assert mgr.steps() == [1] and not (run_dir / "results.json").exists()
    rt = hrl_train._runtime_for(_task(), cfg, "oracle")
    carried = mgr.restore_resume(hrl_train._resume_target(rt, cfg.num_envs))
    assert int(carried["replay"].size) > 0
    assert (np.asarray(carried["worlds"].steps) > 0).any()  # a world in mid-episode
    got = hrl_train.run_hclm(_task(), cfg, run_dir, pick_place_policy="oracle", resume=True)
    assert got["resumed_from_epoch"] == 1 and want["resumed_from_epoch"] is None
    for k in ("resumed_from_epoch", "summary"):
        got.pop(k), want.pop(k)
    assert _untimed(got) == _untimed(want)
    assert ([_untimed(r) for r in metrics.read_metrics(run_dir)]
            == [_untimed(r) for r in metrics.read_metrics(unbroken)])
    got_state, _, _ = hrl_train.load_train_state(run_dir, "latest")
    want_state, _, _ = hrl_train.load_train_state(unbroken, "latest")
    jax.tree_util.tree_map(np.testing.assert_array_equal, got_state, want_state)
    assert not mgr.has_resume(1) and mgr.has_resume(2)  # at the newest epoch only


def test_evaluate_run_reuses_the_saved_option(first_run, tmp_path):
    """Evaluation of a saved HCLM run with its own option (here the oracle), on test seeds."""
    from experiments import evaluate as evaluate_cli

    cfg, run_dir, _, _ = first_run
    assert hrl_train.is_hclm_checkpoint(run_dir) and not hrl_train.is_hclm_checkpoint(tmp_path)
    out = hrl_train.evaluate_run(run_dir, _task(), episodes=2)
    assert out["episodes"] == 2 and out["pick_place_option"].startswith("oracle")
    assert out["method"] == "hclm"
    assert 0 <= out["success_rate"] <= 1 and len(out["success"]) == 2
    # The run's own test of its best epoch ran the same seeds with the same weights.
    saved = json.loads((run_dir / "results.json").read_text())
    if out["epoch"] == saved["best_epoch"]:
        assert out["success"] == saved["test_success"][:2]
        assert out["length"] == saved["test_length"][:2]
    assert out["batch_size"] == cfg.num_envs
    with pytest.raises(ValueError, match="trained on"):
        hrl_train.evaluate_run(run_dir, "cluttered-packing-boxes", episodes=1)
    with pytest.raises(ValueError, match="n_additional"):
        hrl_train.evaluate_run(run_dir, _task(), episodes=1, n_additional=8)
    (tmp_path / "ck").mkdir()
    with pytest.raises(checkpoints.CheckpointError):
        hrl_train.evaluate_run(tmp_path / "ck", episodes=1)
    # The CLI sends an HCLM run to evaluate_run; a BC-only flag is refused.
    assert evaluate_cli.main(["--task", "cluttered-block-insertion", "--checkpoint", str(run_dir),
                              "--policy", "pp-random-push"]) == 2
