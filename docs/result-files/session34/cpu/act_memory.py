"""XLA:CPU cost and memory analysis of the default preset's greedy two-stream BC option (no CLIP,
bfloat16, FFT correlation) at each batch given: the acting of one validation step on that many
worlds. Session 34, issue 12: rollout_batch_size 100. Output: act_memory.txt beside this file."""
import functools, sys
import hclm_jax, jax, jax.numpy as jnp
from experiments import bench_train as bt
from hclm_jax import workspace
from hclm_jax.training import bc_train, bc_policy, bc_update
cfg = bc_train.preset_config("default", method="two-stream")
nets = bc_train.make_networks(cfg.network, 1e-4)
state = bc_train.abstract_train_state(nets)
h, w = workspace.IMAGE_SHAPE
greedy = jax.jit(functools.partial(bc_policy.greedy_actions, nets.pick, nets.place))
for b in map(int, sys.argv[1:]):
    rgb = jax.ShapeDtypeStruct((b, h, w, 3), jnp.uint8)
    height = jax.ShapeDtypeStruct((b, h, w), jnp.float32)
    c = greedy.lower(bc_update._variables(state.pick), bc_update._variables(state.place), rgb, height).compile()
    print(b, bt.xla_analysis(c), flush=True)
