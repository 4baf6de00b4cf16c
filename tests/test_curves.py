"""Learning-curve PNGs drawn from a run's metrics.jsonl (BC and HCLM records; no JAX)."""
import json

from PIL import Image

from hclm_jax.training import curves


def _write(run_dir, records):
    run_dir.mkdir(parents=True)
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def test_bc_and_hclm_curves(tmp_path):
    bc = tmp_path / "bc"
    _write(bc, [{"step": 100, "train/loss_pick": 5.0, "train/loss_place": 9.0},
                {"step": 200, "train/loss_pick": 4.0, "train/loss_place": 7.0,
                 "eval/success_rate": 0.4},
                {"step": 200, "test/success_rate": 0.5}])
    hclm = tmp_path / "hclm"
    _write(hclm, [{"step": e, "epoch": e, "train/success_rate": 0.1 * e,
                   "eval/success_rate": 0.2 * e, "eval/mean_episode_length": 8 - e,
                   "eval/push_count": 1.0, "eval/pick_place_count": 2.0} for e in (1, 2, 3)])
    for run in (bc, hclm):
        path = curves.write_learning_curve(run, "a title")
        assert path == run / curves.CURVE_FILE
        with Image.open(path) as im:
            assert im.format == "PNG" and im.size[0] > 400
    assert curves.write_learning_curve(tmp_path / "empty") is None
