"""``experiments.bench --what train``: XLA's cost and memory analysis of the updates."""
import json
import math

import numpy as np
import pytest

from experiments import bench, bench_train
from hclm_jax.algorithms.hrl_config import HIGH_LEVEL_PUSH
from hclm_jax.training import hrl_train


@pytest.fixture(scope="module")
def hclm_rows():
    return bench_train.run(["small"], ["hclm"], ["touched", "all"], iters=0, out=None,
                           push_maps=["batch"], tasks=["cluttered-block-insertion"])


def test_rows_carry_the_analysis_and_a_projection(hclm_rows):
    for row in hclm_rows:
        assert row["what"] == "train" and row["algorithm"] == "hclm" and "error" not in row
        assert row["gflop"] > 0 and row["temp_gb"] > 0 and row["compile_s"] > 0
        assert row["projected_total_min"] > 0
        assert row["assumptions"]["share"] == bench_train.H100_SHARE["hclm:batch"]
        # --tasks: this CPU counts FLOPs, so each task gets FLOP minutes; no rate was timed
        cell = row["by_task"]["cluttered-block-insertion"]
        assert 0 < cell["h100_min_low"] < cell["h100_min_high"] and "dev_min_low" not in cell
        # the rate that fits the bound: its update minutes fill what the acting and env leave
        for end in ("low", "high"):
            parts = [cell[f"{p}_min_{end}"] for p in ("update", "act", "env")]
            assert sum(parts) == pytest.approx(cell[f"h100_min_{end}"])
            fit = cell[f"fit_updates_per_step_{end}"]
            ups = hrl_train.preset_config("small").hrl.updates_per_step
            assert fit * parts[0] / ups + parts[1] + parts[2] == pytest.approx(
                max(bench_train.LEASE_BOUND_MIN, parts[1] + parts[2]))
        json.dumps(row)


def test_projection_adds_updates_acting_and_batched_env_steps(hclm_rows):
    for row in hclm_rows:
        assert row["act_gflop_dlan"] > 0 and row["act_gflop_option"] > 0
        assert row["act_gflop_per_world_step"] == row["act_gflop_dlan"] + row["act_gflop_option"]
        parts = row["projected_update_s"] + row["projected_act_s"] + row["projected_env_s"]
        assert row["projected_total_min"] == pytest.approx(parts / 60)
        assert row["env_model"] == "h200-bench-env"
    # small preset: 2 epochs x (2 training + 2 validation episodes) + 2 test, 8 steps each
    assert hclm_rows[0]["projected_env_steps"] == (2 * (2 + 2) + 2) * bench_train.EPISODE_LENGTH
    # the acting runs on every world-step: the same share of the same peak as the updates
    row = hclm_rows[0]
    flops_per_s = bench_train.H100_SHARE["hclm:batch"] * bench_train.H100_PEAK_TFLOPS * 1e12
    assert row["projected_act_s"] == pytest.approx(
        row["act_gflop_per_world_step"] * 1e9 * row["projected_env_steps"] / flops_per_s)


def test_env_seconds_follow_the_measured_batch_times():
    slow, (s1, r1), (s256, r256) = (bench_train.GPU_ENV_SLOWDOWN, bench_train.GPU_ENV_BATCH_S[1],
                                    bench_train.GPU_ENV_BATCH_S[256])
    assert bench_train.env_batch_seconds(256) == pytest.approx((s256 * slow, r256 * slow))
    assert bench_train.env_batch_seconds(1) == pytest.approx((s1 * slow, r1 * slow))
    # the H100's own measurements as they are, linear between the batches measured
    (s64, r64), (s100, _) = bench_train.H100_ENV_BATCH_S[64], bench_train.H100_ENV_BATCH_S[100]
    assert bench_train.env_batch_seconds(64) == pytest.approx((s64, r64))
    step, reset = bench_train.env_batch_seconds(32)
    assert step == pytest.approx(s1 * slow + (s64 - s1 * slow) * 31 / 63)
    assert reset == pytest.approx(r1 * slow + (r64 - r1 * slow) * 31 / 63)
    assert bench_train.env_batch_seconds(80)[0] == pytest.approx(s64 + (s100 - s64) * 16 / 36)
    step, reset = bench_train.env_batch_seconds(64)
    # 100 episodes of 8 steps on 64 worlds: ceil(800 / 64) = 13 steps + 8 for the last
    # episodes; ceil(100 / 64) = 2 batched resets + 1
    assert bench_train.env_phase_seconds(100, 8, 64) == pytest.approx(21 * step + 3 * reset)
    # at most as many episodes as worlds: one wave, as long as its longest episode
    step100, reset100 = bench_train.env_batch_seconds(100)
    assert bench_train.env_phase_seconds(100, 8, 100) == pytest.approx(8 * step100 + 2 * reset100)
    assert bench_train.env_phase_seconds(100, 8, 100, 20) == pytest.approx(
        20 * step100 + 2 * reset100)
    assert bench_train.env_phase_seconds(100, 8, 64, 20) == bench_train.env_phase_seconds(100, 8, 64)
    # more episodes than worlds too: the phase ends with its longest episode
    # (ceil(200 / 64) + 2 = 6 steps of throughput, but one episode runs 20)
    assert bench_train.env_phase_seconds(100, 2, 64, 20) == pytest.approx(20 * step + 3 * reset)
    fixed = bench_train.projection(10.0, 4, [(100, 8, 64)], 2.0, share=0.5, peak_tflops=100.0,
                                   env_steps_per_s=40.0)
    assert fixed["env_model"] == "fixed-rate" and fixed["projected_env_s"] == pytest.approx(20.0)
    assert fixed["projected_update_s"] == pytest.approx(10e9 * 4 / 50e12)
    assert fixed["projected_act_s"] == pytest.approx(2e9 * 800 / 50e12)


def test_touched_rotations_cut_the_update_work(hclm_rows):
    touched, full = hclm_rows
    assert touched["online_rotations"] == "touched" and full["online_rotations"] == "all"
    # 3 of 12 rotated copies get forward and backward, all 12 only the target's forward.
    assert touched["gflop"] < 0.6 * full["gflop"]
    assert touched["temp_gb"] < full["temp_gb"]


@pytest.mark.slow  # four compiles, one of them the slowly compiled lax.map update (about 3 min)
def test_push_transitions_cost_their_expected_share(hclm_rows):
    """An update with push maps for push transitions only (the default preset's) costs the FLOPs
    of maps for every transition less the saving on the pick&place share."""
    touched = hclm_rows[0]
    assert touched["push_maps"] == "batch" and "push_share" not in touched
    rows = bench_train.run(["small"], ["hclm"], ["touched"], iters=0, out=None,
                           push_maps=["push-transitions"], push_share=0.5)
    for row in rows:
        assert row["push_maps"] == "push-transitions" and row["push_share"] == 0.5
        assert row["gflop_every_transition_maps"] == pytest.approx(touched["gflop"], rel=1e-6)
        push, high = row["gflop_push_transition"], row["gflop_pick_place_transition"]
        assert 0 < high < 0.5 * push
        saving = row["batch"] * (1 - row["push_share"]) * (push - high)
        assert row["gflop"] == pytest.approx(row["gflop_every_transition_maps"] - saving)
        assert 0 < row["gflop"] < row["gflop_every_transition_maps"]


def test_needed_push_maps_cost_the_rows_their_passes_compute(hclm_rows):
    """``push_maps="needed"``: the every-transition-maps FLOPs less the expected rows its
    online and target passes skip, timed on mixed batches, projected at its own measured
    share."""
    touched = hclm_rows[0]
    (row,) = bench_train.run(["small"], ["hclm"], ["touched"], iters=0, out=None,
                             push_maps=["needed"], push_share=0.5, bootstrap_share=0.25)
    assert "error" not in row and row["push_maps"] == "needed"
    b, c = row["batch"], row["update_chunk"]
    assert (b, c) == (2, 4)  # the small preset's batch of 2: one pass of every row, or none
    assert row["online_rows_computed"] == pytest.approx(b * (1 - 0.5 ** 2))
    assert row["target_rows_computed"] == pytest.approx(b * (1 - 0.75 ** 2))
    assert row["gflop_every_transition_maps"] == pytest.approx(touched["gflop"], rel=1e-6)
    skipped = ((b - row["online_rows_computed"]) * row["gflop_online_maps_row"]
               + (b - row["target_rows_computed"]) * row["gflop_target_maps_row"])
    assert row["gflop"] == pytest.approx(row["gflop_every_transition_maps"] - skipped)
    assert 0 < row["gflop_online_maps_row"] and 0 < row["gflop_target_maps_row"]
    assert 0 < row["gflop"] < row["gflop_every_transition_maps"]
    assert row["assumptions"]["share"] == bench_train.H100_SHARE["hclm:needed"]
    # the batches its update is timed on (--iters > 0) hold pushes and bootstrapping pushes at
    # about the shares asked for
    tc = hrl_train.static_train_config(hrl_train.preset_config("small"))
    batches = bench_train._mixed_hrl_batches(tc, 50, 8, 0.5, 0.25)
    push = np.concatenate([np.asarray(x.a_high) == HIGH_LEVEL_PUSH for x in batches])
    boots = np.concatenate([np.asarray(x.r_t) > 0 for x in batches])
    assert not (boots & ~push).any()
    assert abs(push.mean() - 0.5) < 0.06 and abs(boots.mean() - 0.25) < 0.05


def test_bad_lists_are_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--presets", "gpu"])
    assert "--presets must be a comma-separated list" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--act-chunks", "preset,all"])
    assert "--act-chunks must list 'preset' and counts >= 0; got 'all'" in capsys.readouterr().err
    assert bench_train.parse_chunks("preset, 0,8") == [None, 0, 8]
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--correlations", "conv,dft"])
    assert "--correlations must be a comma-separated list" in capsys.readouterr().err


def test_a_bc_row_takes_the_correlation_asked_for_and_its_measured_share():
    """``--correlations fft`` on the small preset (whose own is "conv"): the row says so and
    projects at the share measured for that BC update."""
    (row,) = bench_train.run(["small"], ["bc-transporter"], ["touched"], iters=0, out=None,
                             correlations=["fft"], tasks=["cluttered-stack-block-pyramid",
                                                          "stack-block-pyramid"])
    assert "error" not in row and row["algorithm"] == "bc-transporter"
    assert row["correlation"] == "fft" and row["gflop"] > 0
    assert row["assumptions"]["share"] == bench_train.H100_SHARE["bc-transporter:fft"]
    # --tasks: the clean task of each, once; FLOP minutes (this CPU counts them), no rate timed
    (cell,) = row["by_task"].values()
    assert list(row["by_task"]) == ["stack-block-pyramid"] and "dev_min_low" not in cell
    assert (cell["eval_low"], cell["eval_high"]) == (6.0, 12.0)  # the clean oracle, the limit
    assert 0 < cell["h100_min_low"] < cell["h100_min_high"]
    assert cell["h100_min_low"] == pytest.approx(
        sum(cell[f"{p}_min_low"] for p in ("update", "act", "env")))
    # the update minutes do not depend on the episodes; the env's follow the lengths
    cfg = bench_train.bc_config(row)
    assert cfg.network.correlation == "fft" and cfg.network.backbone == "resnet43"
    assert cell["update_min_low"] == cell["update_min_high"] == pytest.approx(
        row["projected_update_s"] / 60)
    phases = [(cfg.eval_episodes, 6.0, cfg.rollout_batch_size, 6)] * (
        cfg.steps // cfg.eval_every) + [(cfg.test_episodes, 6.0, cfg.rollout_batch_size, 6)]
    assert cell["env_min_low"] == pytest.approx(
        sum(bench_train.env_phase_seconds(*ph) for ph in phases) / 60)
    for method in ("transporter", "two-stream"):
        for corr in ("conv", "fft"):  # every BC row of every preset finds its share
            assert 0 < bench_train.default_share(f"bc-{method}", corr) < 1


def test_chunked_acting_counts_whole_chunks_of_the_worlds_that_need_each_network():
    """``act_chunk``'s projection: the high level everywhere, the push maps and the option on
    their shares of the worlds rounded up to whole chunks (binomial expectation, by hand)."""
    # 4 worlds, chunks of 2, share 1/2: n ~ Bin(4, 1/2) = [1, 4, 6, 4, 1] / 16 needs
    # ceil(n / 2) = [0, 1, 1, 2, 2] chunks: 20 / 16 chunks of 2 of 4 worlds = 0.625
    assert bench_train.computed_share(4, 2, 0.5) == pytest.approx(0.625)
    assert bench_train.computed_share(1, 1, 0.3) == pytest.approx(0.3)
    assert bench_train.computed_share(64, 64, 0.5) == pytest.approx(1.0)
    row = {"act_gflop_dlan": 100.0, "act_gflop_high": 10.0, "act_gflop_option": 40.0}
    assert bench_train.chunked_acting_gflops(dict(row), 4, 0) == 140.0
    assert bench_train.chunked_acting_gflops(dict(row), 4, 2, 0.5) == pytest.approx(10 + 62.5 + 25.0)
    assert bench_train.chunked_acting_gflops(dict(row), 1, 1, 0.25) == pytest.approx(10 + 25 + 30)


@pytest.mark.slow  # about 3 min (compiles the small preset's policy step); CI time (session 24)
def test_acting_rate_times_the_policy_step(monkeypatch):
    """``acting_rate``: the small preset's policy step with one world per pass
    (``act_chunk=1``), compiled and timed (a positive, finite rate); a chunk size that fails
    (here act_chunk 0, made to raise as if out of memory) is recorded and the others stand."""
    import math

    from hclm_jax.training import bc_train, hrl_train

    real = hrl_train.policy_step

    def policy_step(cfg, *args):
        if cfg.hrl.act_chunk == 0:
            raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory (simulated)")
        return real(cfg, *args)

    monkeypatch.setattr(bench_train.hrl_train, "policy_step", policy_step)
    cfg = hrl_train.preset_config("small")
    out = bench_train.acting_rate(cfg, bc_train.preset_config("small", method="two-stream").network,
                                  1, chunks=(None, 1))  # None: the preset's own, 0 here
    assert set(out["act_decisions_per_s"]) == set(out["act_compile_s"]) == {1}
    assert all(math.isfinite(r) and r > 0 for r in out["act_decisions_per_s"].values())
    assert out["act_errors"] == {0: "RESOURCE_EXHAUSTED: Out of memory (simulated)"}


def test_measured_projection_reads_the_measured_rates():
    """The device's own projection: updates at the measured updates/s, acting at the measured
    world-decisions/s of the preset's chunk (else the FLOP-based seconds), the env model's
    seconds; nothing without a measured update rate."""
    row = {"projected_updates": 1000.0, "projected_env_steps": 600.0, "projected_act_s": 7.0,
           "projected_env_s": 50.0, "updates_per_s": 4.0, "act_decisions_per_s": {8: 20.0}}
    got = bench_train.measured_projection(row, 8)
    assert got["measured_update_s"] == pytest.approx(250.0)
    assert got["measured_act_s"] == pytest.approx(30.0) and got["measured_acting"] == "measured"
    assert got["measured_total_min"] == pytest.approx((250.0 + 30.0 + 50.0) / 60)
    flops = bench_train.measured_projection(row, 1)  # no rate measured for chunk 1
    assert flops["measured_act_s"] == 7.0 and flops["measured_acting"] == "flops"
    # a GPU row's FLOPs leave out cuDNN's convolutions: its FLOP-based acting is labelled
    gpu = bench_train.measured_projection({**row, "flops_counted": False}, 1)
    assert gpu["measured_act_s"] == 7.0 and gpu["measured_acting"] == "gpu-flops-undercounted"
    assert bench_train.measured_projection({**row, "updates_per_s": None}) == {}


def test_timed_updates_can_be_profiled(tmp_path, capsys):
    """``--profile``: two more calls after the timed ones under ``jax.profiler.trace`` leave a
    Perfetto trace; ``--profile`` without timed updates is refused."""
    import jax
    import jax.numpy as jnp

    f = jax.jit(lambda x: x * 2.0 + 1.0)
    rate = bench_train._timed(f, lambda out: (jnp.ones(4) if out is None else out,), 2,
                              tmp_path / "trace")
    assert rate > 0
    assert list((tmp_path / "trace").rglob("*.trace.json.gz"))
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--iters", "0", "--profile", str(tmp_path)])
    assert "give --iters > 0" in capsys.readouterr().err


def test_task_lengths_follow_the_oracle_and_the_step_limit(monkeypatch):
    """Training length: the oracle's over the uniform high level's pick&place share, capped at
    the step limit (the limit where no oracle length is measured); validation: the paper's HCLM
    length to the step limit."""
    from experiments.report import PAPER_TABLE_II

    cprg = bench_train.task_lengths("cluttered-place-red-in-green")
    assert cprg["train"] == pytest.approx(1.98 / (1 - bench_train.TRAIN_PUSH_SHARE))
    assert (cprg["eval_low"], cprg["eval_high"]) == (
        PAPER_TABLE_II["hclm"]["cluttered-place-red-in-green"][1], 12.0)
    assert bench_train.task_lengths("cluttered-stack-block-pyramid")["train"] == 20.0  # capped
    stacking = bench_train.task_lengths("cluttered-block-stacking")
    assert stacking["oracle"] == 13.21 and stacking["train"] == 20.0  # capped
    # A task without a measured oracle length trains at its step limit.
    monkeypatch.delitem(bench_train.ORACLE_LENGTHS, "cluttered-packing-boxes")
    packing = bench_train.task_lengths("cluttered-packing-boxes")
    assert packing["oracle"] is None and packing["train"] == packing["step_limit"] == 30.0


def test_reproject_gives_each_task_its_protocol_from_a_saved_row(tmp_path, capsys):
    """``--reproject FILE``: a saved GPU row's measured rates give each task's protocol minutes,
    updates = epochs x episodes x training length, with the acting at the saved (string-keyed)
    rate; no FLOP minutes from a GPU row; a file without HCLM rows is a usage error."""
    cfg = hrl_train.preset_config("default")
    hc = cfg.hrl
    row = {"what": "train", "algorithm": "hclm", "preset": "default", "push_maps": "needed",
           "gflop": 500.0, "updates_per_s": 10.0, "act_gflop_dlan": 50.0, "act_gflop_high": 1.0,
           "act_gflop_option": 10.0, "act_decisions_per_s": {str(hc.act_chunk): 200.0},
           "flops_counted": False, "device": "gpu: test"}
    path = tmp_path / "rows.jsonl"
    path.write_text(json.dumps({"what": "env"}) + "\n" + json.dumps(row) + "\n")
    out = tmp_path / "out.jsonl"
    bench.main(["--what", "train", "--reproject", str(path), "--tasks",
                "cluttered-block-insertion,cluttered-packing-boxes", "--out", str(out)])
    (saved,) = [json.loads(x) for x in out.read_text().splitlines()]
    assert set(saved["by_task"]) == {"cluttered-block-insertion", "cluttered-packing-boxes"}
    for task, cell in saved["by_task"].items():
        lengths = bench_train.task_lengths(task)
        hc = hrl_train.preset_config("default", task=task).hrl  # 0.11 on packing-boxes
        updates = hc.epochs * hc.episodes_per_epoch * lengths["train"] * hc.updates_per_step
        assert cell["updates_low"] == cell["updates_high"] == pytest.approx(updates)
        assert "h100_min_low" not in cell and cell["dev_min_low"] < cell["dev_min_high"]
        world_steps = updates / hc.updates_per_step + (
            hc.epochs * hc.validation_episodes + hc.test_episodes) * lengths["eval_low"]
        env_s = sum(bench_train.env_phase_seconds(e, n, cfg.num_envs, longest) for e, n, longest in (
            [(hc.epochs * hc.episodes_per_epoch, lengths["train"], None)]
            + [(hc.validation_episodes, lengths["eval_low"], lengths["step_limit"])] * hc.epochs
            + [(hc.test_episodes, lengths["eval_low"], lengths["step_limit"])]))
        assert cell["dev_min_low"] == pytest.approx(
            (updates / 10.0 + world_steps / 200.0 + env_s) / 60)
    assert "cluttered-packing-boxes" in capsys.readouterr().out
    path.write_text(json.dumps({"what": "env"}) + "\n")
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--reproject", str(path)])
    assert "holds no HCLM or BC row" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--reproject", str(path), "--tasks", "block-insertion"])
    assert "takes cluttered tasks" in capsys.readouterr().err


def test_reproject_gives_each_clean_task_a_bc_protocol_from_a_saved_row(tmp_path, capsys):
    """A saved GPU BC row: each named task's clean task gets the default preset's 6000 updates
    at the measured rate and its validations and test at the oracle's length (low) and the
    step limit (high), all 100 episodes of a phase in one wave."""
    from hclm_jax.training import bc_train

    row = {"what": "train", "algorithm": "bc-two-stream", "preset": "default",
           "correlation": "fft", "gflop": 170.0, "updates_per_s": 12.0,
           "act_gflop_option": 13.0, "flops_counted": False, "device": "gpu: test"}
    path = tmp_path / "rows.jsonl"
    path.write_text(json.dumps(row) + "\n")
    (out,) = bench_train.reproject(path, ["cluttered-packing-boxes", "block-insertion"])
    assert list(out["by_task"]) == ["packing-boxes", "block-insertion"]
    cfg = bc_train.preset_config("default", method="two-stream")
    assert cfg.rollout_batch_size == cfg.eval_episodes == cfg.test_episodes == 100
    flops_per_s = bench_train.H100_SHARE["bc-two-stream:fft"] * bench_train.H100_PEAK_TFLOPS * 1e12
    for task, cell in out["by_task"].items():
        assert "h100_min_low" not in cell and cell["dev_min_low"] < cell["dev_min_high"]
        assert cell["measured_acting"] == "gpu-flops-undercounted"  # a GPU row's FLOPs
        for end in ("low", "high"):
            n = cell[f"eval_{end}"]
            phases = cfg.steps // cfg.eval_every + 1
            env_s = phases * bench_train.env_phase_seconds(100, n, 100, math.ceil(n))
            act_s = 13.0e9 * phases * 100 * n / flops_per_s
            assert cell[f"dev_min_{end}"] == pytest.approx((6000 / 12.0 + act_s + env_s) / 60)
    assert out["by_task"]["packing-boxes"]["eval_low"] == bench_train.BC_ORACLE_LENGTHS[
        "packing-boxes"]
    assert out["by_task"]["block-insertion"]["eval_high"] == 3.0  # its step limit
    assert "bc-two-stream default corr:fft" in capsys.readouterr().out


def test_a_larger_replay_batch_keeps_the_samples_per_world_step(hclm_rows):
    """``--replay-batches``: the update at twice the preset's batch costs about twice the FLOPs
    and the protocol runs half as many updates, sampling as many transitions per world-step."""
    (row,) = bench_train.run(["small"], ["hclm"], ["touched"], iters=0, out=None,
                             push_maps=["batch"], replay_batches=[4],
                             tasks=["cluttered-block-insertion"])
    (base,) = [r for r in hclm_rows if r["online_rotations"] == "touched"]
    assert (base["batch"], row["batch"]) == (2, 4)
    assert row["samples_per_step"] == base["samples_per_step"] == 2 * base["updates_per_step"]
    assert row["updates_per_step"] == pytest.approx(base["updates_per_step"] / 2)
    assert row["projected_updates"] == pytest.approx(base["projected_updates"] / 2)
    assert row["gflop"] == pytest.approx(2 * base["gflop"], rel=0.1)
    assert row["projected_env_steps"] == base["projected_env_steps"]
    # by_task reads the row's batch: half the updates per task too
    cell, base_cell = (r["by_task"]["cluttered-block-insertion"] for r in (row, base))
    assert cell["updates_low"] == pytest.approx(base_cell["updates_low"] / 2)
    assert "at batch 4" in row["protocol"]


def test_scaled_batch_and_its_list_are_checked():
    cfg = hrl_train.preset_config("default")
    assert bench_train.scaled_batch(cfg, None) is cfg and bench_train.scaled_batch(cfg, 8) is cfg
    big = bench_train.scaled_batch(cfg, 32)
    assert big.hrl.replay.batch_size == 32 and big.hrl.replay.min_size >= 32
    assert big.hrl.updates_per_step * 32 == pytest.approx(cfg.hrl.updates_per_step * 8)
    assert bench_train.parse_batches("preset, 16,32") == [None, 16, 32]
    for bad in ("0", "x", "", "16,-2"):
        with pytest.raises(ValueError, match="--replay-batches"):
            bench_train.parse_batches(bad)


def test_reproject_reads_a_saved_rows_replay_batch(tmp_path):
    """A GPU row measured at batch 32 (``--replay-batches 32``) reprojects at batch 32: a quarter
    of the default preset's updates per task."""
    hc = hrl_train.preset_config("default", task="cluttered-packing-boxes").hrl
    row = {"what": "train", "algorithm": "hclm", "preset": "default", "push_maps": "needed",
           "gflop": 2000.0, "updates_per_s": 5.0, "act_gflop_dlan": 50.0, "act_gflop_high": 1.0,
           "act_gflop_option": 10.0, "act_decisions_per_s": {str(hc.act_chunk): 200.0},
           "flops_counted": False, "device": "gpu: test", "batch": 32}
    path = tmp_path / "rows.jsonl"
    path.write_text(json.dumps(row) + "\n")
    (out,) = bench_train.reproject(path, ["cluttered-packing-boxes"])
    lengths = bench_train.task_lengths("cluttered-packing-boxes")
    cell = out["by_task"]["cluttered-packing-boxes"]
    assert cell["updates_low"] == pytest.approx(
        hc.epochs * hc.episodes_per_epoch * lengths["train"] * hc.updates_per_step * 8 / 32)
