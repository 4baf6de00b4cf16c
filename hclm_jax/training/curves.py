"""Learning curves of a run, drawn from its ``metrics.jsonl`` into ``RUN_DIR/learning_curve.png``.

BC runs (records with ``train/loss_pick``): validation success rate against updates (left axis)
and the pick / place losses (right panel). HCLM runs (records with ``epoch``): validation
success rate and mean episode length per epoch, and pushes / pick&places per validation
episode. The runs call ``write_learning_curve`` after every validation, so a killed run keeps
the curve of what it did. Matplotlib's Agg backend (no display).
"""
from __future__ import annotations

import os
from pathlib import Path

from hclm_jax.training import metrics as metrics_lib

CURVE_FILE = "learning_curve.png"


def _series(records, x_key: str, y_key: str) -> tuple[list, list]:
    pts = [(r[x_key], r[y_key]) for r in records if r.get(y_key) is not None and x_key in r]
    return [p[0] for p in pts], [p[1] for p in pts]


def write_learning_curve(run_dir: str | os.PathLike, title: str = "") -> Path | None:
    """Draw the curve of ``run_dir/metrics.jsonl``; returns the PNG's path (None: no records, or
    a process other than process 0 of a run over several, which draws nothing)."""
    if not metrics_lib._writes_files():
        return None
    import matplotlib  # lazy: matplotlib costs about 1 s and only the curve needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use("Agg")

    run_dir = Path(run_dir)
    records = metrics_lib.read_metrics(run_dir)
    if not records:
        return None
    hclm = any("epoch" in r for r in records)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    if hclm:
        recs = [r for r in records if "epoch" in r]
        x, y = _series(recs, "epoch", "eval/success_rate")
        ax1.plot(x, y, "o-", label="validation success")
        x, y = _series(recs, "epoch", "train/success_rate")
        ax1.plot(x, y, "s--", alpha=0.6, label="training episodes' success")
        ax1.set_xlabel("epoch")
        ax1b = ax1.twinx()
        x, y = _series(recs, "epoch", "eval/mean_episode_length")
        ax1b.plot(x, y, "^:", color="tab:red", label="validation mean length")
        ax1b.set_ylabel("mean episode length")
        ax1b.legend(loc="lower right", fontsize=8)
        for key, label in (("eval/push_count", "pushes / episode"),
                           ("eval/pick_place_count", "pick&places / episode")):
            x, y = _series(recs, "epoch", key)
            ax2.plot(x, y, "o-", label=label)
        ax2.set_xlabel("epoch")
        ax2.set_title("validation: primitives per episode", fontsize=9)
    else:
        x, y = _series(records, "step", "eval/success_rate")
        ax1.plot(x, y, "o-", label="validation success")
        ax1.set_xlabel("BC updates")
        for key, label in (("train/loss_pick", "pick loss"), ("train/loss_place", "place loss")):
            x, y = _series(records, "step", key)
            ax2.plot(x, y, label=label)
        ax2.set_xlabel("BC updates")
        ax2.set_title("training loss (chunk means)", fontsize=9)
    test = [r for r in records if r.get("test/success_rate") is not None]
    if test:
        ax1.axhline(test[-1]["test/success_rate"], color="k", lw=0.8, ls="--",
                    label=f"test success {test[-1]['test/success_rate']:.2f}")
    ax1.set_ylim(-0.02, 1.02)
    ax1.set_ylabel("success rate")
    ax1.legend(loc="upper left", fontsize=8)
    ax2.legend(fontsize=8)
    fig.suptitle(title or run_dir.name, fontsize=10)
    fig.tight_layout()
    path = run_dir / CURVE_FILE
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return path
