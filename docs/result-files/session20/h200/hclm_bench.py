"""GPU lease helper (session 20): the HCLM default-preset update's rate alone, acting only at
the preset's act_chunk (act_chunk 0 at 64 worlds ran out of memory beside a BC run)."""
import json, sys
import hclm_jax  # noqa: F401
from experiments import bench_train as bt
orig = bt.acting_rate
def safe(config, option, iters, chunks=None):
    try:
        return orig(config, option, iters, chunks=(config.hrl.act_chunk,))
    except Exception as e:  # noqa: BLE001
        print("acting failed:", str(e).splitlines()[0][:200], flush=True)
        return {}
bt.acting_rate = safe
rows = bt.run(["default"], ["hclm"], ["touched"], int(sys.argv[1]), None)
with open(sys.argv[2], "w") as f:
    for r in rows:
        f.write(json.dumps(r, default=str) + "\n")
