"""Session 37's A/B of the default-preset HCLM (DLAN) update on a GPU (issue 12): one Adam per
parameter leaf against one flat Adam (``HRLConfig.flat_optimizer``), each the jitted
``hrl.update_step`` that ``experiments.bench --what train`` times, on the bench's batch of
push transitions (``bench_train._hrl_batch``: every row a push with a bootstrap, the costliest
kind), timed in blocks in one process, the SM clock after each block.

    python3 rate_hclm.py OUT.jsonl VARIANT[,VARIANT...] BLOCKS PER_BLOCK   (RATE_PRESET: default)
"""
import functools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp

from experiments import bench_train
from hclm_jax import runtime
from hclm_jax.algorithms import hrl
from hclm_jax.training import hrl_train

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rate37 import smi  # noqa: E402

runtime.enable_compilation_cache()


def main(out, variants, blocks, per):
    for variant in variants.split(","):
        config = hrl_train.preset_config(os.environ.get("RATE_PRESET", "default"))
        config = hrl_train.with_hrl(config, flat_optimizer={"per-leaf": False, "flat": True}[variant])
        tc = hrl_train.static_train_config(config)
        b = config.train.hrl.replay.batch_size
        batch = bench_train._hrl_batch(tc, b)
        state = hrl.init_train_state(jax.random.key(1), tc, batch.obs_tm1[:1])
        update = jax.jit(functools.partial(hrl.update_step, config=tc), donate_argnums=(0,))
        epoch = jnp.int32(0)
        t0 = time.perf_counter()
        state = jax.block_until_ready(update(state, batch, epoch)[0])
        first_s = time.perf_counter() - t0
        for blk in range(int(blocks)):
            t = time.perf_counter()
            for _ in range(int(per)):
                state, m, _ = update(state, batch, epoch)
            jax.block_until_ready(state)
            row = {"variant": variant, "block": blk, "updates": int(per), "batch": b,
                   "push_maps": config.train.hrl.push_maps,
                   "updates_per_s": int(per) / (time.perf_counter() - t), "first_call_s": first_s,
                   "metrics": {k: float(v) for k, v in m.items() if jnp.ndim(v) == 0},
                   "smi": smi(), "device": str(jax.devices()[0]), "unix_time": time.time()}
            print(json.dumps(row), flush=True)
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")
        del state


if __name__ == "__main__":
    main(*sys.argv[1:])
