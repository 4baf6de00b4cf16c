"""Seconds of one BC checkpoint save (``checkpoints.CheckpointManager.save``, as ``bc_train``
calls it at each validation) of the default preset's two-stream train state (pick and place
nets, Adam state; no CLIP), on whatever device JAX uses, three saves in a fresh directory.
Session 25's H100 run spent 5.3-6.8 s per validation outside the updates and the episodes;
this tells how much of that the save alone takes here. Session 34, issue 12.

    python docs/result-files/session34/cpu/checkpoint_save.py DIR
"""
import sys
import time

import hclm_jax  # noqa: F401
import jax
import numpy as np

from hclm_jax.training import bc_train, checkpoints

cfg = bc_train.preset_config("default", method="two-stream")
nets = bc_train.make_networks(cfg.network, cfg.bc.learning_rate)
state = jax.block_until_ready(bc_train.init_train_state(nets, jax.random.key(1), load_clip=False))
gb = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(state)) / 1e9
ckpt = checkpoints.CheckpointManager(sys.argv[1], cfg.checkpoint_config(), metric="eval/success_rate")
for i, step in enumerate((1000, 2000, 3000)):
    t = time.perf_counter()
    ckpt.save(step, state, {"eval/success_rate": 0.5 + 0.1 * i})
    print(f"save {step}: {time.perf_counter() - t:.2f} s for {gb:.2f} GB", flush=True)
