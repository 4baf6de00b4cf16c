"""Several HCLM seeds in one run (``HCLMConfig.seeds``, ``hrl_seeds``; issue 16 item 2) equal one
run per seed: a 2-seed run of the small preset (the test-defined two-block task and the task
oracle as the option, as in tests/test_hrl_train.py) against the two one-seed runs of the same
seeds, record by record; the several-seed results.json; a resume where one seed is an epoch
behind the other.
"""
import dataclasses
import json
import shutil

import numpy as np
import pytest

from hclm_jax.training import checkpoints, hrl_seeds, hrl_train, metrics
from tests.test_hrl_train import _config, _task, _untimed, numpy_variables

SEEDS = (3, 5)


def _cfg(seeds=()):
    cfg = hrl_train.with_hrl(_config(epochs=2), act_chunk=1)
    return dataclasses.replace(cfg, seeds=seeds) if seeds else cfg


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("hclm_seeds")
    singles = {}
    for s in SEEDS:
        cfg = dataclasses.replace(_cfg(), seed=s)
        singles[s] = hrl_train.run_hclm(_task(), cfg, root / f"one_{s}", "oracle",
                                        init_variables=numpy_variables(cfg, s))
    cfg = _cfg(SEEDS)
    multi = hrl_train.run_hclm(_task(), cfg, root / "multi", "oracle",
                               init_variables=[numpy_variables(cfg, s) for s in SEEDS])
    return root, singles, multi


def _close(a, b, path=""):
    """Records equal: discrete values exactly, floats to 1e-4 (another XLA program)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, float) and b is not None:
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5, err_msg=path)
    else:
        assert a == b, path


def test_two_seeds_in_one_run_equal_two_runs(runs):
    root, singles, multi = runs
    for s in SEEDS:
        one = [_untimed(r) for r in metrics.read_metrics(root / f"one_{s}")]
        both = [_untimed(r) for r in metrics.read_metrics(root / "multi" / f"seed_{s}")]
        assert [r["step"] for r in both] == [r["step"] for r in one]
        for a, b in zip(one, both):
            _close(a, b)
        seed_res = json.loads((root / "multi" / f"seed_{s}" / "results.json").read_text())
        for k in ("test_success", "test_length", "best_epoch", "epochs", "updates",
                  "env_steps", "train_seeds"):
            assert seed_res[k] == singles[s][k], k
        assert seed_res["config"]["seed"] == s and seed_res["config"]["seeds"] == []
        # Each seed's directory is a one-seed run: it loads as one.
        state, cfg, _ = hrl_train.load_train_state(root / "multi" / f"seed_{s}", "latest")
        assert cfg.seed == s and not cfg.seeds
    # The seeds are independent runs, not one run twice.
    a, b = (metrics.read_metrics(root / f"one_{s}")[0] for s in SEEDS)
    assert a["train/loss"] != b["train/loss"]


def test_several_seed_results_give_mean_and_std(runs):
    root, singles, multi = runs
    on_disk = json.loads((root / "multi" / "results.json").read_text())
    rates = [singles[s]["test_success_rate"] for s in SEEDS]
    lengths = [singles[s]["test_mean_episode_length"] for s in SEEDS]
    assert on_disk["seeds"] == list(SEEDS)
    assert [r["seed"] for r in on_disk["per_seed"]] == list(SEEDS)
    assert [r["test_success_rate"] for r in on_disk["per_seed"]] == rates
    np.testing.assert_allclose(on_disk["test_success_rate"], np.mean(rates))
    np.testing.assert_allclose(on_disk["test_success_rate_std"], np.std(rates))
    np.testing.assert_allclose(on_disk["test_mean_episode_length"], np.mean(lengths))
    assert on_disk["updates"] == sum(singles[s]["updates"] for s in SEEDS)
    assert on_disk["config"]["seeds"] == list(SEEDS)
    assert "mean ± std over seeds" in on_disk["summary"]
    # experiments.evaluate's path for a several-seed run: each seed's best epoch again.
    ev = hrl_seeds.evaluate_seeds(root / "multi", _task(), episodes=2)
    assert ev["seeds"] == list(SEEDS) and ev["epoch"] == [singles[s]["best_epoch"] for s in SEEDS]
    assert [r["success_rate"] for r in ev["per_seed"]] == rates
    np.testing.assert_allclose(ev["success_rate_std"], np.std(rates))
    # The report lists the run once, as mean ± std, not each seed's results.json beside it.
    from experiments import report

    rows = [r for r in report.collect_runs([root / "multi"]) if r["kind"] == "train"]
    assert len(rows) == 1 and rows[0]["n_seeds"] == 2
    assert "(2 seeds)" in report._success(rows[0])


@pytest.mark.slow  # about 2 min; CI time (session 24)
def test_resume_with_one_seed_an_epoch_behind(runs, tmp_path):
    """A run killed between two seeds' checkpoints: the seed behind trains its epoch alone (the
    other waits), then both are tested."""
    root, _, multi = runs
    run = tmp_path / "multi"
    shutil.copytree(root / "multi", run)
    (run / "results.json").unlink()
    behind = checkpoints.CheckpointManager(run / f"seed_{SEEDS[1]}" / "checkpoints", None)
    assert behind.steps() == [1, 2]
    shutil.rmtree(checkpoints._step_dir(behind.root, 2))
    assert checkpoints.CheckpointManager(behind.root, None).latest_step() == 1
    res = hrl_train.run_hclm(_task(), _cfg(SEEDS), run, "oracle", resume=True)
    assert [r["epochs"] for r in res["per_seed"]] == [2, 2]
    epochs = [r["epoch"] for r in metrics.read_metrics(run / f"seed_{SEEDS[1]}")
              if "train/episodes" in r]
    assert epochs == [1, 2]
    ahead = [r["epoch"] for r in metrics.read_metrics(run / f"seed_{SEEDS[0]}")
             if "train/episodes" in r]
    assert ahead == [1, 2]  # the seed ahead did not train again
    # Without resume, nothing is overwritten.
    with pytest.raises(FileExistsError, match="results.json"):
        hrl_train.run_hclm(_task(), _cfg(SEEDS), run, "oracle")


def test_seeds_config_is_checked():
    with pytest.raises(ValueError, match="seeds"):
        dataclasses.replace(_cfg(), seeds=(1,))
    with pytest.raises(ValueError, match="seeds"):
        dataclasses.replace(_cfg(), seeds=(1, 1))
    assert _cfg(SEEDS).checkpoint_config() == _cfg().checkpoint_config()
    assert _cfg(SEEDS).run_seeds == SEEDS and _cfg().run_seeds == (0,)
    assert hrl_seeds.seed_config(_cfg(SEEDS), 5).seed == 5
