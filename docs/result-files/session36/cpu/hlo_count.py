"""Session 36 (issue 12): the top-level instructions of XLA's optimized program of one
default-preset BC update (batch 8, as ``experiments.bench --what train`` builds it), compiled
for this CPU, by opcode; and the parameter leaves of its two networks. A GPU's program has other
fusions, but the counts say how many kernels each method's update is made of. The optional
second argument swaps the networks' optimizer: ``flat`` Adam over one vector of each network's
parameters (``optax.flatten``), ``sgd`` (no optimizer state: what Adam itself adds).

    python docs/result-files/session36/cpu/hlo_count.py two-stream|transporter [per-leaf|flat|sgd]
"""
import collections
import functools
import json
import re
import sys
import time

import hclm_jax  # noqa: F401
import jax
import jax.numpy as jnp
import optax
from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.training import bc_train
method = sys.argv[1]
variant = sys.argv[2] if len(sys.argv) > 2 else "per-leaf"
if variant == "flat":
    bc.make_optimizer = lambda learning_rate, params: optax.flatten(optax.adam(learning_rate))
elif variant == "sgd":
    bc.make_optimizer = lambda learning_rate, params: optax.sgd(learning_rate)
elif variant != "per-leaf":
    raise SystemExit(f"optimizer variant must be per-leaf, flat or sgd, got {variant!r}")
cfg = bc_train.preset_config("default", method=method)
nets = bc_train.make_networks(cfg.network, cfg.bc.learning_rate)
h, w = workspace.IMAGE_SHAPE
n = 8
data = {"rgb": jax.ShapeDtypeStruct((n, h, w, 3), jnp.uint8),
        "height": jax.ShapeDtypeStruct((n, h, w), jnp.float32),
        "p0": jax.ShapeDtypeStruct((n, 2), jnp.int32), "p1": jax.ShapeDtypeStruct((n, 2), jnp.int32),
        "rot": jax.ShapeDtypeStruct((n,), jnp.int32)}
state = bc_train.abstract_train_state(nets)
leaves = jax.tree_util.tree_leaves(state.pick.params) + jax.tree_util.tree_leaves(state.place.params)
print("param leaves", len(leaves), "params", sum(x.size for x in leaves),
      "state leaves", len(jax.tree_util.tree_leaves(state)))
update = jax.jit(functools.partial(bc_train.sampled_update, nets, cfg.bc, cfg.batch_size))
t = time.time()
lowered = update.lower(state, data, jax.random.key(0))
comp = lowered.compile()
print("compile s", round(time.time() - t, 1))
txt = comp.as_text()
entry = txt[txt.index("ENTRY"):]
entry = entry[:entry.index("\n}\n")]
ops = collections.Counter()
for line in entry.splitlines()[1:]:
    m = re.search(r"=\s*\S+\s+([a-z\-]+)\(", line)
    if m:
        ops[m.group(1)] += 1
print(json.dumps({"method": method, "optimizer": variant, "entry_ops": sum(ops.values()), "by_op": ops.most_common(15)}))
