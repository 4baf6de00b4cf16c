"""Several HCLM seeds in one run against one (issue 16's table): the cpu preset's DLAN (width 16
at 80 x 40, batch 4, 2 updates per env step, one world per seed) on the tests' two-block task
with the oracle option, 2 epochs of 6 episodes; epoch 2's rates (compiled, steady state)."""
import dataclasses, json, sys, time
from pathlib import Path
sys.path.insert(0, "/work/main")
import hclm_jax  # noqa
from hclm_jax import runtime
runtime.enable_compilation_cache()
from hclm_jax.training import hrl_train, metrics
from tests.test_hrl_train import _task

out = Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
base = hrl_train.preset_config("cpu", progress=False)
base = hrl_train.with_hrl(base, epochs=2, episodes_per_epoch=6, validation_episodes=2,
                          test_episodes=1)
base = dataclasses.replace(base, compare_pick_place_only=False)
rows = []
for seeds in ((0,), (0, 1), (0, 1, 2)):
    cfg = dataclasses.replace(base, seeds=seeds if len(seeds) > 1 else (), seed=seeds[0])
    d = out / f"s{len(seeds)}"
    t0 = time.perf_counter()
    hrl_train.run_hclm(_task(), cfg, d, "oracle")
    wall = time.perf_counter() - t0
    dirs = [d] if len(seeds) == 1 else [d / f"seed_{s}" for s in seeds]
    ep2 = [next(r for r in metrics.read_metrics(x) if r.get("epoch") == 2) for x in dirs]
    round_s = max(r["train/wall_s"] for r in ep2)
    steps = sum(r["train/env_steps"] for r in ep2)
    upd = sum(r["train/updates"] for r in ep2)
    row = {"seeds": len(seeds), "epoch2_wall_s": round_s, "seed_env_steps": steps,
           "seed_updates": upd, "seed_env_steps_per_s": steps / round_s,
           "seed_updates_per_s": upd / round_s, "run_wall_s": wall,
           "per_seed_epoch2_wall_s": [r["train/wall_s"] for r in ep2],
           "per_seed_env_steps": [r["train/env_steps"] for r in ep2]}
    rows.append(row)
    print(json.dumps(row), flush=True)
    with open(out / "overhead.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
