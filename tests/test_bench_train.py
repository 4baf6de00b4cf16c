"""``experiments.bench --what train``: XLA's cost and memory analysis of the updates."""
import json

import pytest

from experiments import bench, bench_train


@pytest.fixture(scope="module")
def hclm_rows():
    return bench_train.run(["small"], ["hclm"], ["touched", "all"], iters=0, out=None)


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


def test_bad_lists_are_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--what", "train", "--presets", "gpu"])
    assert "--presets must be a comma-separated list" in capsys.readouterr().err
