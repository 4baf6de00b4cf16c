"""Which piece of a 2-seed step is slow on this CPU: policy, env step, store+update (vmapped)
against the one-seed pieces (cpu preset DLAN, tests' two-block task, oracle option)."""
import dataclasses, sys, time
sys.path.insert(0, "/work/main")
import hclm_jax  # noqa
from hclm_jax import runtime
runtime.enable_compilation_cache()
import jax, jax.numpy as jnp, numpy as np
from hclm_jax.algorithms import hrl
from hclm_jax.training import hrl_train, hrl_seeds, hrl_loop
from hclm_jax.training.hrl_eval import _example_obs
from tests.test_hrl_train import _task

cfg = dataclasses.replace(hrl_train.preset_config("cpu", progress=False), compare_pick_place_only=False)
rt = hrl_train._runtime_for(_task(), cfg, "oracle")
S = int(sys.argv[1])
sp = hrl_seeds.SeedPrograms(rt, S)
ts1 = hrl.init_train_state(jax.random.PRNGKey(0), cfg.train, _example_obs(cfg))
rs1 = rt.buffer.init()
keys, _ = hrl_train._episode_keys(0, cfg.num_envs)
w1 = rt.reset(keys)
def T(f, n=3):
    f(); t = time.perf_counter()
    for _ in range(n): out = f()
    jax.block_until_ready(out); return (time.perf_counter() - t) / n
# fill replays with 12 transitions
st = lambda t: jax.tree.map(lambda *x: jnp.stack(x), *([t] * S))
tsS, wS = st(ts1), st(w1)
k = jax.random.PRNGKey(1)
a1, rec1 = rt.policy(ts1.variables, k, w1, jnp.float32(1), jnp.float32(0.5))
new1, info1 = rt.step(w1, a1)
items1, failed1 = hrl_loop.transition_items(rt.view, rec1, new1, info1)
for _ in range(12):
    rs1 = rt.store(rs1, items1, failed1)
rsS = st(rs1)
kS = jnp.stack([k] * S)
print("one-seed policy s", T(lambda: rt.policy(ts1.variables, k, w1, jnp.float32(1), jnp.float32(0.5))))
print(f"{S}-seed policy s", T(lambda: sp.policy(tsS.variables, kS, wS, jnp.float32(1), jnp.full((S,), 0.5, jnp.float32))))
print("one-seed step s", T(lambda: rt.step(w1, a1)))
aS = st(a1)
print(f"{S}-seed step s", T(lambda: sp.step(wS, aS, jnp.ones(S, bool))))
def u1():
    global ts1, rs1
    ts1, rs1, m = rt.update(ts1, rs1, k, jnp.int32(0), jnp.float32(0.4)); return m
def uS():
    global tsS, rsS
    tsS, rsS, m = sp.update(tsS, rsS, kS, jnp.zeros(S, jnp.int32), jnp.full((S,), 0.4, jnp.float32), jnp.ones(S, bool)); return m
print("one-seed update s", T(u1))
print(f"{S}-seed update s", T(uS))
