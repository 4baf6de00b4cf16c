"""Session 36: Adam over one flat vector (``optax.flatten``, ``next-gpu/bc_rate_flat.py``)
gives the parameters of ``bc.make_optimizer``'s per-leaf Adam, on the cpu preset's two-stream
PickNet parameters after 3 steps of random gradients.

    python docs/result-files/session36/cpu/flat_adam_check.py
"""
import jax
import numpy as np
import optax

from hclm_jax.algorithms import bc
from hclm_jax.training import bc_train

cfg = bc_train.preset_config("cpu", method="two-stream")
nets = bc_train.make_networks(cfg.network, cfg.bc.learning_rate)
params = bc_train.init_train_state(nets, jax.random.key(0), load_clip=False).pick.params
opts = {"per-leaf": bc.make_optimizer(cfg.bc.learning_rate, params),
        "flat": optax.flatten(optax.adam(cfg.bc.learning_rate))}
out = {}
for name, opt in opts.items():
    p, s = params, opt.init(params)
    for i in range(3):
        leaves, tree = jax.tree_util.tree_flatten(p)
        keys = jax.random.split(jax.random.key(10 + i), len(leaves))
        g = tree.unflatten([jax.random.normal(k, x.shape, x.dtype) for k, x in zip(keys, leaves)])
        u, s = jax.jit(opt.update)(g, s, p)
        p = optax.apply_updates(p, u)
    out[name] = p
diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
           for a, b in zip(jax.tree_util.tree_leaves(out["per-leaf"]),
                           jax.tree_util.tree_leaves(out["flat"])))
n = len(jax.tree_util.tree_leaves(params))
print(f"{n} leaves, {sum(x.size for x in jax.tree_util.tree_leaves(params))} params: "
      f"max |per-leaf - flat| after 3 Adam steps = {diff:.3g}")
