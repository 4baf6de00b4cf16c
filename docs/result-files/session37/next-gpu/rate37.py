"""Session 37's A/B of the default-preset two-stream BC update on a GPU (issue 12): the
per-leaf Adam against one flat Adam per network (``BCConfig.flat_optimizer``), each called
as ``bc_train.make_chunk_fn`` calls it in ``experiments.train`` (one jitted update per step,
the state donated, keys from ``split``), timed in blocks in one process, with the SM
clock after each block and, with ``--profile DIR``, a Perfetto trace of 2 updates of each.

The data are 8 zero transitions (as ``experiments.bench --what train``): the update's cost
does not depend on them.

    python3 rate37.py OUT.jsonl VARIANT[,VARIANT...] BLOCKS PER_BLOCK [--profile DIR]

VARIANT: per-leaf or flat. Each JSON line: variant, block, updates_per_s, first_call_s (the
compile and one update), the allocator settings and the device.
"""
import dataclasses
import functools
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp

from hclm_jax import runtime, workspace
from hclm_jax.training import bc_train

runtime.enable_compilation_cache()  # HCLM_JAX_CACHE: a later process loads these programs

SMI = ["nvidia-smi", "--query-gpu=clocks.sm,temperature.gpu,power.draw,utilization.gpu",
       "--format=csv,noheader"]


def smi() -> str:
    try:
        return subprocess.run(SMI, capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception as e:  # noqa: BLE001
        return f"nvidia-smi failed: {e}"


def main(out, variants, blocks, per, *rest):
    profile = rest[1] if len(rest) > 1 and rest[0] == "--profile" else None
    h, w = workspace.IMAGE_SHAPE
    n = 8
    data = {"rgb": jnp.zeros((n, h, w, 3), jnp.uint8), "height": jnp.zeros((n, h, w), jnp.float32),
            "p0": jnp.full((n, 2), 40, jnp.int32), "p1": jnp.full((n, 2), 80, jnp.int32),
            "rot": jnp.zeros((n,), jnp.int32)}
    for variant in variants.split(","):
        cfg = bc_train.preset_config(os.environ.get("RATE_PRESET", "default"), method="two-stream")
        cfg = dataclasses.replace(cfg, bc=dataclasses.replace(
            cfg.bc, flat_optimizer={"per-leaf": False, "flat": True}[variant]))
        nets = bc_train.make_networks(cfg.network, cfg.bc.learning_rate, cfg.bc.flat_optimizer)
        state = bc_train.init_train_state(nets, jax.random.key(1), load_clip=False)
        one = jax.jit(functools.partial(bc_train.sampled_update, nets, cfg.bc, cfg.batch_size),
                      donate_argnums=(0,))  # make_chunk_fn's update (one seed)

        def chunk(state, key, n):
            for k in jax.random.split(key, n):
                state, m = one(state, data, k)
            return state, m

        t0 = time.perf_counter()
        state, m = chunk(state, jax.random.key(0), 1)
        jax.block_until_ready(state)
        first_s = time.perf_counter() - t0
        for b in range(int(blocks)):
            t = time.perf_counter()
            state, m = chunk(state, jax.random.key(b + 1), int(per))
            jax.block_until_ready(state)
            row = {"variant": variant, "block": b, "updates": int(per),
                   "updates_per_s": int(per) / (time.perf_counter() - t), "first_call_s": first_s,
                   "loss_place": float(m["loss_place"]), "smi": smi(),
                   "preallocate": os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", "default"),
                   "mem_fraction": os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION", "default"),
                   "xla_flags": os.environ.get("XLA_FLAGS", ""), "device": str(jax.devices()[0]),
                   "unix_time": time.time()}
            print(json.dumps(row), flush=True)
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")
        if profile:
            with jax.profiler.trace(os.path.join(profile, variant), create_perfetto_trace=True):
                state, m = chunk(state, jax.random.key(99), 2)
                jax.block_until_ready(state)
        del state


if __name__ == "__main__":
    main(*sys.argv[1:])
