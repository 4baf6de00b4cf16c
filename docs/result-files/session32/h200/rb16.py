"""Session 31's second GPU call (issue 12): the default preset's HCLM update at replay batch
16 (updates_per_step 0.5, the same 8 samples per world-step), compiled and timed as
``bench_train.bench_hclm`` does (8 mixed batches at push share 0.56 and bootstrap share 0.25,
20 timed updates after one untimed), without the acting benchmark (the lease's budget).
Prints one JSON line; the FLOPs are XLA:CPU's (session 30: 21 244 GFLOP per update)."""
import functools, itertools, json, sys, time
import jax, jax.numpy as jnp
from experiments import bench_train as bt
from hclm_jax.algorithms import hrl
from hclm_jax.training import hrl_train

b = int(sys.argv[1]) if len(sys.argv) > 1 else 16
preset = sys.argv[2] if len(sys.argv) > 2 else "default"
config = bt.scaled_batch(hrl_train.preset_config(preset), b)
config = hrl_train.with_hrl(config, online_rotations="touched", push_maps="needed")
tc = hrl_train.static_train_config(config)
batch = bt._hrl_batch(tc, b)
example = batch.obs_tm1[:1]
state = jax.eval_shape(lambda k: hrl.init_train_state(k, tc, example), jax.random.key(0))
update = jax.jit(functools.partial(hrl.update_step, config=tc))
epoch = jnp.int32(0)
compiled, lower_s, compile_s = bt._compile(update, state, batch, epoch)
row = {"batch": b, "updates_per_step": config.hrl.updates_per_step, "lower_s": lower_s,
       "compile_s": compile_s, **bt.xla_analysis(compiled)}
print(json.dumps(row), flush=True)
batches = bt._mixed_hrl_batches(tc, b, 8, bt.PUSH_SHARE, bt.BOOTSTRAP_SHARE)
real = hrl.init_train_state(jax.random.key(1), tc, example)
turns = itertools.cycle(batches)
row["updates_per_s"] = bt._timed(compiled, lambda out: (real if out is None else out[0], next(turns), epoch), 20)
row["device"] = str(jax.devices()[0].device_kind)
print(json.dumps(row), flush=True)
