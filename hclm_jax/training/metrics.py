"""Metrics of a run: flat dicts appended as JSON lines, and tqdm progress helpers.

Each record is one flat dict (STYLE "Training"): ``{"step": ..., "wall_time": ...,
"train/loss_pick": ..., "train/steps_per_s": ..., "eval/success_rate": ...}``, written at epoch
boundaries to ``RUN_DIR/metrics.jsonl``. Values are converted to plain floats/ints (JAX and NumPy
scalars included); non-finite floats are written as null so every line stays valid JSON.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from tqdm.auto import tqdm

METRICS_FILE = "metrics.jsonl"
_T0 = time.perf_counter()  # process start (about): the clock of ``status`` lines


def scalar(value: Any) -> Any:
    """A plain Python scalar (or str/None) for JSON; arrays of size 1 included."""
    if isinstance(value, (str, bool)) or value is None:
        return value
    arr = np.asarray(value)
    if arr.size != 1:
        raise ValueError(f"metric values must be scalars, got shape {arr.shape}")
    v = arr.reshape(()).item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def flatten(prefix: str, values: Mapping[str, Any]) -> dict:
    """``{"loss": 1}`` -> ``{"prefix/loss": 1}`` (nested mappings joined with '/')."""
    out = {}
    for k, v in values.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(key, v))
        else:
            out[key] = v
    return out


def _writes_files() -> bool:
    """Whether this process writes files: process 0 (``sharding.is_main_process``; imported
    here so that reading metrics does not start JAX)."""
    from hclm_jax import sharding

    return sharding.is_main_process()


class MetricsWriter:
    """Appends flat metric dicts to ``run_dir/metrics.jsonl`` (resumed runs keep appending).

    ``wall_time`` of a record is seconds since this writer started plus ``wall_time_offset``
    (the wall time already spent by the run before a resume). With several processes only
    process 0 writes (``sharding.is_main_process``); the others return the same records.
    """

    def __init__(self, run_dir: str | os.PathLike, wall_time_offset: float = 0.0):
        self.path = Path(run_dir) / METRICS_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._t0 = time.perf_counter() - wall_time_offset

    def wall_time(self) -> float:
        return time.perf_counter() - self._t0

    def write(self, step: int, metrics: Mapping[str, Any]) -> dict:
        record = {"step": int(step), "wall_time": round(self.wall_time(), 3)}
        record.update({k: scalar(v) for k, v in metrics.items()})
        if _writes_files():
            with open(self.path, "a") as f:
                f.write(json.dumps(record) + "\n")
        return record


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """All records of a ``metrics.jsonl`` (or of ``run_dir/metrics.jsonl``)."""
    p = Path(path)
    if p.is_dir():
        p = p / METRICS_FILE
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


TIMING_FIELDS = {
    "wall_time_s": "this command, start to results.json: demo collection, compilation, training, "
                   "validation and test (= command_wall_time_s)",
    "command_wall_time_s": "this command, start to results.json (the same as wall_time_s)",
    "run_wall_time_s": "the run's clock in metrics.jsonl: every session of the run, resumes "
                       "included, from the first training step to the last record",
    "train_wall_time_s": "BC only: the training loop (updates and validation), resumes included",
}


def timing_fields(command_s: float, run_s: float, train_s: float | None = None) -> dict:
    """The timings of a results.json, each named for what it measures (``TIMING_FIELDS``, which
    is written beside them as ``timings``)."""
    out = {"wall_time_s": float(command_s), "command_wall_time_s": float(command_s),
           "run_wall_time_s": float(run_s)}
    if train_s is not None:
        out["train_wall_time_s"] = float(train_s)
    out["timings"] = {k: TIMING_FIELDS[k] for k in out}
    return out


# Key prefixes of the records written after training (the test of the best checkpoint).
TEST_PREFIXES = ("test/", "test_untrained/", "test_pick_place_only/")


def rewind(run_dir: str | os.PathLike, step: int) -> int:
    """Drop the records of ``run_dir/metrics.jsonl`` that a run continuing from ``step`` (its
    latest checkpoint; 0 for a fresh start) writes again: those after ``step`` and the test
    records (keys ``TEST_PREFIXES``). A killed run leaves such records when it died after
    writing them and before its next checkpoint, or during its test; without the rewind its
    resumed run would repeat them. The file is replaced atomically. Returns the records dropped.
    """
    path = Path(run_dir) / METRICS_FILE
    if not path.exists():
        return 0
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    records = []
    for i, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except ValueError:
            if i < len(lines) - 1:
                raise
            # The torn last line of a write the kill cut short: dropped.
    keep = [r for r in records if r.get("step", 0) <= step
            and not any(k.startswith(TEST_PREFIXES) for k in r)]
    if len(keep) < len(lines) and _writes_files():
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in keep))
        os.replace(tmp, path)
    return len(lines) - len(keep)


def last_wall_time(path: str | os.PathLike) -> float:
    """Wall time of the last record (0 if none): the offset of a resumed run's writer."""
    records = read_metrics(path)
    return float(records[-1].get("wall_time") or 0.0) if records else 0.0


def progress_bar(total: int, initial: int = 0, desc: str = "", enabled: bool = True):
    """A tqdm bar on stderr (disabled when ``enabled`` is False or stderr is not a TTY and
    ``HCLM_JAX_PROGRESS`` is not set)."""
    show = enabled and (sys.stderr.isatty() or bool(os.environ.get("HCLM_JAX_PROGRESS")))
    return tqdm(total=total, initial=initial, desc=desc, disable=not show, dynamic_ncols=True,
                leave=False)


def track(iterable: Iterable, total: int | None = None, desc: str = "", enabled: bool = True):
    """``tqdm(iterable)`` with the same enabling rule as ``progress_bar``."""
    show = enabled and (sys.stderr.isatty() or bool(os.environ.get("HCLM_JAX_PROGRESS")))
    return tqdm(iterable, total=total, desc=desc, disable=not show, dynamic_ncols=True, leave=False)


def status(message: str, enabled: bool = True) -> None:
    """One progress line on stderr, ``[elapsed s] message``, elapsed since the process imported
    this module; shown whether or not stderr is a terminal (bars are not), so logs of runs in
    the background show each phase (compiling, epochs, validation, test). Written through
    ``tqdm.write`` so that open bars are not garbled. ``HCLM_JAX_QUIET=1`` silences them."""
    if not enabled or os.environ.get("HCLM_JAX_QUIET"):
        return
    tqdm.write(f"[{time.perf_counter() - _T0:7.1f} s] {message}", file=sys.stderr)
    sys.stderr.flush()
