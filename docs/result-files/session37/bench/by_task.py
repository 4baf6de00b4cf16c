"""Session 37: the default-preset two-stream BC protocol per clean task at the rates this
session's H100 measured (issue 12's 10-minute bound), as session 36 did for its H200 rate:
``bench_train.bc_by_task`` on session 25's CPU row (its FLOPs and acting cost) with
``updates_per_s`` replaced by each measured rate.

    python docs/result-files/session37/bench/by_task.py
"""
import json

from experiments import bench_train
from hclm_jax.env import tasks

ROW_FILE = "docs/result-files/session25/bench_train_default_fft_cpu.jsonl"
RATES = {"per-leaf Adam, rate37 (H100, session 37)": 17.15,
         "flat Adam, rate37 (H100, session 37)": 19.04,
         "flat Adam, the run's chunks (H100, session 37)": 19.05,
         "per-leaf Adam, session 36's run (H200)": 9.03}

rows = [json.loads(l) for l in open(ROW_FILE) if l.strip()]
row = next(r for r in rows if r.get("algorithm") == "bc-two-stream" and r.get("preset") == "default")
assumptions = {"share": None, "peak_tflops": bench_train.H100_PEAK_TFLOPS, "env_steps_per_s": None}
names = [t for t in tasks.names() if t.startswith("cluttered-")] or tasks.names()
for label, rate in RATES.items():
    cells = bench_train.bc_by_task({**row, "updates_per_s": rate}, names, assumptions)
    print(json.dumps({"rate": label, "updates_per_s": rate,
                      "dev_min": {t: [round(c["dev_min_low"], 2), round(c["dev_min_high"], 2)]
                                  for t, c in cells.items()}}))
