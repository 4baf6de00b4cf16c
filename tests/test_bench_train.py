"""``experiments.bench --what train``: XLA's cost and memory analysis of the updates."""
import json

import pytest

from experiments import bench, bench_train


@pytest.fixture(scope="module")
def hclm_rows():
    return bench_train.run(["small"], ["hclm"], ["touched", "all"], iters=0, out=None,
                           push_maps=["batch"])


def test_rows_carry_the_analysis_and_a_projection(hclm_rows):
    for row in hclm_rows:
        assert row["what"] == "train" and row["algorithm"] == "hclm" and "error" not in row
        assert row["gflop"] > 0 and row["temp_gb"] > 0 and row["compile_s"] > 0
        assert row["projected_total_min"] > 0 and row["assumptions"]["share"] == bench_train.H100_SHARE
        json.dumps(row)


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


def test_bad_lists_are_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--presets", "gpu"])
    assert "--presets must be a comma-separated list" in capsys.readouterr().err
