"""Session 34's short GPU check (issue 12): the default preset's BC update, built as
``experiments.bench --what train`` builds it (``bench_train.bench_bc``: batch 8, no CLIP,
bfloat16, the FFT correlation, 8 zero samples), timed in blocks in one fresh process on a GPU
that has run nothing yet, with the SM clock and throttle reasons after each block.

Session 25's two-stream bench row (10.27 updates/s) ran in a fresh process after a 9-minute BC
run; that run's own update rate was 16.4-17.4 until its first validation and 10.2-12.7 after.
A fresh process on a fresh GPU tells which of the two the bench's number is.

    python3 bc_rate.py OUT.jsonl METHOD:BLOCKS:PER_BLOCK[:PRESET] [...]   (PRESET: default)

With BC_RATE_PROFILE=DIR, two more updates of each method run under ``jax.profiler.trace``
(a Perfetto trace in DIR/METHOD): whether the GPU idles between kernels (a host that cannot
keep up) or runs them back to back (session 25's Transporter trace: 2283 kernels per update,
no gap over 50 us).
"""
import os
import functools
import json
import subprocess
import sys
import time

import hclm_jax  # noqa: F401
import jax
import jax.numpy as jnp

from hclm_jax import workspace
from hclm_jax.training import bc_train

SMI = ["nvidia-smi", "--query-gpu=clocks.sm,clocks.mem,temperature.gpu,power.draw,"
       "clocks_throttle_reasons.active", "--format=csv,noheader"]


def smi() -> str:
    try:
        return subprocess.run(SMI, capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception as e:  # noqa: BLE001
        return f"nvidia-smi failed: {e}"


def main(out, *specs):
    for spec in specs:
        method, blocks, per, *preset = spec.split(":")
        cfg = bc_train.preset_config(preset[0] if preset else "default", method=method)
        nets = bc_train.make_networks(cfg.network, cfg.bc.learning_rate)
        h, w = workspace.IMAGE_SHAPE
        n = 8
        data = {"rgb": jnp.zeros((n, h, w, 3), jnp.uint8),
                "height": jnp.zeros((n, h, w), jnp.float32),
                "p0": jnp.full((n, 2), 40, jnp.int32), "p1": jnp.full((n, 2), 80, jnp.int32),
                "rot": jnp.zeros((n,), jnp.int32)}
        update = jax.jit(functools.partial(bc_train.sampled_update, nets, cfg.bc,
                                           cfg.batch_size))
        state = bc_train.init_train_state(nets, jax.random.key(1), load_clip=False)
        key = jax.random.key(0)
        t0 = time.perf_counter()
        state = jax.block_until_ready(update(state, data, key))[0]
        first_s = time.perf_counter() - t0
        for b in range(int(blocks)):
            t = time.perf_counter()
            for _ in range(int(per)):
                state = update(state, data, key)[0]
            jax.block_until_ready(state)
            row = {"method": method, "preset": cfg.preset, "correlation": cfg.network.correlation, "block": b,
                   "updates": int(per), "updates_per_s": int(per) / (time.perf_counter() - t),
                   "first_call_s": first_s, "smi": smi(), "device": str(jax.devices()[0])}
            print(json.dumps(row), flush=True)
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")
        if os.environ.get("BC_RATE_PROFILE"):
            with jax.profiler.trace(os.path.join(os.environ["BC_RATE_PROFILE"], method),
                                    create_perfetto_trace=True):
                for _ in range(2):
                    state = update(state, data, key)[0]
                jax.block_until_ready(state)


if __name__ == "__main__":
    main(*sys.argv[1:])
