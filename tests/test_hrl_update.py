"""HRL update of DLAN: X(a) and TSUS gradients, priorities, target cadence, a tiny learning run, act."""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace
from hclm_jax.algorithms import hrl, q_targets
from hclm_jax.algorithms.hrl_config import (HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH, HRLConfig,
                                            SEQConfig)
from hclm_jax.networks import dlan
from hclm_jax.networks.two_stream import TwoStreamConfig
from param_init import numpy_variables

TINY = dlan.DLANConfig(
    two_stream=TwoStreamConfig(use_clip=False, rgb_width=2, decoder_width=4, depth_width=2),
    image_shape=(32, 16), n_rotations=12, high_width=4, high_hidden=8)
CONFIG = hrl.HRLTrainConfig(dlan=TINY, hrl=HRLConfig(
    learning_rate=3e-3, tau=2, target_update_period=4,
    seq=SEQConfig(sigma_x=2.0, sigma_y=1.0, k_x=3, k_y=1)))
B = 4
K0 = 3  # executed push: bin 3, at image pixel (16, 8)


def fast_init(module, *args, seed=0):
    """He-normal kernels, every other leaf 0 (``param_init``; these tests' numbers assume it)."""
    return numpy_variables(module, *args, seed=seed, unit_norm=False)


def _obs(seed):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, size=(B, 32, 16, 3), dtype=np.uint8)
    height = np.zeros((B, 32, 16), np.float32)
    height[:, 12:20, 4:12] = 0.04  # one block
    return workspace.network_input(jnp.asarray(rgb), jnp.asarray(height))


def make_batch(a_high=HIGH_LEVEL_PUSH, is_random=False, r_t=0.0, done=False, seed=0):
    u, v, inside = dlan.image_to_map_pixel(16, 8, K0, TINY)
    assert bool(inside)
    full = lambda x, dt: jnp.full((B,), x, dt)  # noqa: E731
    return hrl.HRLBatch(obs_tm1=_obs(seed), a_high=full(a_high, jnp.int32), push_k=full(K0, jnp.int32),
                        push_u=full(u, jnp.int32), push_v=full(v, jnp.int32),
                        is_random_push=full(is_random, bool), r_t=full(r_t, jnp.float32),
                        done_t=full(done, bool), obs_t=_obs(seed + 1),
                        weights=jnp.linspace(0.5, 1.0, B).astype(jnp.float32))


@pytest.fixture(scope="module")
def state():
    obs = _obs(0)
    variables = fast_init(dlan.DLAN(TINY), obs)
    return hrl.init_train_state(jax.random.key(0), CONFIG, obs, variables=variables)


@pytest.fixture(scope="module")
def loss_grad():
    return jax.jit(jax.grad(hrl.hrl_loss, has_aux=True), static_argnames="config")


def _max_abs(tree):
    return max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(tree))


def _push_only(grads):
    """Gradients of parameters only the push branch uses: the RGB U-Net decoder and the depth
    stream's decoder stages."""
    depth = grads["fcn"]["depth_stream"]
    return [grads["fcn"]["rgb_decoder"]] + [depth[k] for k in depth if k in
                                            ("stage6a", "stage6b", "stage7a", "stage7b", "stage8a",
                                             "stage8b", "stage9a", "stage9b")]


def test_no_push_transitions_no_push_gradient(state, loss_grad):
    batch = make_batch(a_high=HIGH_LEVEL_PICK_PLACE, r_t=1.0)
    grads, aux = loss_grad(state.params, state.target_params, state.batch_stats, batch, 0, CONFIG)
    push_only = _push_only(grads)
    assert len(push_only) == 9
    assert all(_max_abs(g) == 0.0 for g in push_only)
    assert _max_abs(grads["high_level"]) > 0 and _max_abs(grads["fcn"]["rgb_encoder"]) > 0
    assert float(aux["loss_push"]) == 0.0 and float(aux["loss_high"]) > 0
    # With pushes, the push branch does get gradient.
    grads, _ = loss_grad(state.params, state.target_params, state.batch_stats, make_batch(r_t=1.0), 0,
                         CONFIG)
    assert _max_abs(grads["fcn"]["rgb_decoder"]) > 0


def test_tsus_random_failed_push_before_tau_has_no_high_level_gradient(state, loss_grad):
    args = (state.params, state.target_params, state.batch_stats)
    random_fail = make_batch(is_random=True, r_t=0.0)
    for epoch, want_high in [(0, False), (1, False), (2, False), (5, False)]:
        grads, aux = loss_grad(*args, random_fail, epoch, CONFIG)
        assert (_max_abs(grads["high_level"]) > 0) == want_high, epoch
        assert float(jnp.max(aux["gate"])) == 0.0
        assert _max_abs(grads["fcn"]["rgb_decoder"]) > 0  # the push option still learns
    greedy_fail = make_batch(is_random=False, r_t=0.0)
    for epoch, want_high in [(1, False), (2, True)]:  # tau = 2: stage two updates greedy pushes
        grads, _ = loss_grad(*args, greedy_fail, epoch, CONFIG)
        assert (_max_abs(grads["high_level"]) > 0) == want_high, epoch
    grads, aux = loss_grad(*args, make_batch(is_random=True, r_t=0.75), 0, CONFIG)
    assert _max_abs(grads["high_level"]) > 0 and float(jnp.min(aux["gate"])) == 1.0


def test_no_tsus_ablation_updates_the_high_level_on_every_push(state, loss_grad):
    """``use_tsus=False`` (paper Table IV, "w/o TSUS"): a failed random push before tau, which
    TSUS keeps from the high level, now updates it."""
    import dataclasses

    cfg = dataclasses.replace(CONFIG, hrl=dataclasses.replace(CONFIG.hrl, use_tsus=False))
    grads, aux = loss_grad(state.params, state.target_params, state.batch_stats,
                           make_batch(is_random=True, r_t=0.0), 0, cfg)
    assert float(jnp.min(aux["gate"])) == 1.0 and _max_abs(grads["high_level"]) > 0


@pytest.mark.parametrize("mode", ["implicit-greedy", "alternating"])
def test_without_learned_high_level_only_the_push_branch_trains(state, loss_grad, mode):
    """"HCLM w/o hierarchical policy" and the alternating high level learn no high-level Q: a
    rewarded pick&place gives no gradient at all, a push still trains the push branch."""
    import dataclasses

    cfg = dataclasses.replace(CONFIG, hrl=dataclasses.replace(CONFIG.hrl, high_level=mode))
    args = (state.params, state.target_params, state.batch_stats)
    grads, aux = loss_grad(*args, make_batch(a_high=HIGH_LEVEL_PICK_PLACE, r_t=1.0), 3, cfg)
    assert _max_abs(grads) == 0.0 and float(aux["loss_high"]) == 0.0
    assert float(jnp.max(aux["priorities"])) == 0.0
    grads, aux = loss_grad(*args, make_batch(r_t=0.75), 3, cfg)
    assert _max_abs(grads["high_level"]) == 0.0 and _max_abs(grads["fcn"]["rgb_decoder"]) > 0
    assert float(jnp.min(aux["priorities"])) > 0


def test_priorities_finite_positive_and_as_documented(state, loss_grad):
    batch = make_batch(r_t=0.75)
    batch = batch.replace(a_high=jnp.array([0, 1, 0, 1], jnp.int32),
                          is_random_push=jnp.array([True, False, False, True]),
                          r_t=jnp.array([0.0, 1.0, 0.75, -0.2], jnp.float32))
    _, aux = loss_grad(state.params, state.target_params, state.batch_stats, batch, 0, CONFIG)
    p = np.asarray(aux["priorities"])
    assert p.shape == (B,) and np.all(np.isfinite(p)) and np.all(p > 0)
    gate = np.asarray(aux["gate"])
    np.testing.assert_array_equal(gate, [0.0, 1.0, 1.0, 1.0])  # random failed push before tau
    is_push = np.array([1, 0, 1, 0])
    want = is_push * np.abs(aux["td_push"]) + gate * np.abs(aux["td_high"])
    np.testing.assert_allclose(p, want, rtol=1e-6)
    assert np.all(np.asarray(aux["td_push"])[is_push == 0] == 0)


def test_target_network_hard_update_cadence(state):
    batch = make_batch(r_t=1.0)
    init = state.params
    s = state
    snapshots = []
    for _ in range(5):
        s, metrics, prio = hrl.update_step(s, batch, 0, CONFIG)
        snapshots.append(s)
        assert all(bool(jnp.isfinite(m)) for m in metrics.values())
        # every row a rewarded, non-terminal push: every row's target maps enter its loss
        assert float(metrics["train/bootstrap_push_fraction"]) == 1.0
    same = lambda a, b: all(bool(jnp.array_equal(x, y)) for x, y in  # noqa: E731
                            zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    assert [int(x.step) for x in snapshots] == [1, 2, 3, 4, 5]
    for x in snapshots[:3]:
        assert same(x.target_params, init) and not same(x.params, init)
    assert same(snapshots[3].target_params, snapshots[3].params)  # copied after update 4
    assert same(snapshots[4].target_params, snapshots[3].params)
    assert not same(snapshots[4].target_params, snapshots[4].params)


def test_learns_a_rewarded_push():
    """Reward 1 for the push at (bin K0, pixel), terminal: within 60 updates the loss falls below
    0.01, the push maps fit the SEQ target over its region, Q at the executed pixel rises from 0
    toward its target 1, and the high-level Q(push) reaches 1."""
    obs = _obs(0)
    variables = fast_init(dlan.DLAN(TINY), obs)

    def zero_last_layers(path, x):  # Q starts at 0 everywhere: a clean start for the threshold
        name = jax.tree_util.keystr(path)
        last = any(f"'{n}'" in name for n in ("head_b", "stage9a", "stage9b", "fc2"))
        return jnp.zeros_like(x) if last and "kernel" in name else x

    variables = jax.tree_util.tree_map_with_path(zero_last_layers, variables)
    s = hrl.init_train_state(jax.random.key(0), CONFIG, obs, variables=variables)
    batch = make_batch(r_t=1.0, done=True).replace(weights=jnp.ones((B,), jnp.float32))
    k, u, v = K0, int(batch.push_u[0]), int(batch.push_v[0])
    losses = []
    for _ in range(60):
        s, metrics, prio = hrl.update_step(s, batch, 3, CONFIG)
        losses.append(float(metrics["train/loss"]))
    assert float(metrics["train/bootstrap_push_fraction"]) == 0.0  # terminal: no bootstrap
    out = jax.jit(dlan.DLAN(TINY).apply)(s.variables, batch.obs_tm1)
    assert losses[-1] < 0.01 and losses[-1] < 0.05 * losses[0], (losses[0], losses[-1])
    target, mask = q_targets.seq_target(jnp.int32(k), jnp.int32(u), jnp.int32(v), jnp.float32(1.0),
                                        jnp.float32(0.0), jnp.bool_(True), map_shape=TINY.map_shape,
                                        gamma=CONFIG.hrl.gamma, config=CONFIG.hrl.seq)
    mask = np.asarray(mask * dlan.valid_push_mask(TINY), bool)
    assert float(target[k, u, v]) == 1.0 and mask.sum() > 12
    for i in range(B):
        err = np.asarray(out.q_push[i])[mask] - np.asarray(target)[mask]
        assert abs(err.mean()) < 0.05 and np.sqrt((err ** 2).mean()) < 0.2, i
    q_exec = np.asarray(out.q_push[:, k, u, v])
    assert np.all(q_exec > 0.6) and np.all(q_exec < 1.2), q_exec
    np.testing.assert_allclose(out.q_high[:, HIGH_LEVEL_PUSH], 1.0, atol=0.05)
    assert np.all(np.asarray(prio) < 0.5)


def test_act_greedy_and_random(state):
    obs = _obs(0)
    greedy = hrl.act(state.variables, jax.random.key(1), obs, 0.0, 0.0, CONFIG)
    out = jax.jit(dlan.DLAN(TINY).apply)(state.variables, obs)
    q = np.asarray(dlan.invalid_to(out.q_push, TINY))
    for i in range(B):
        k, u, v = np.unravel_index(np.argmax(q[i]), q[i].shape)
        assert (int(greedy.push.k[i]), int(greedy.push.u[i]), int(greedy.push.v[i])) == (k, u, v)
        assert int(greedy.high.action[i]) == int(jnp.argmax(out.q_high[i]))
        row, col, inside = dlan.map_to_image_pixel(k, u, v, TINY)
        assert bool(inside) and greedy.pixel[i].tolist() == [int(row), int(col)]
    assert not bool(greedy.push.is_random.any()) and not bool(greedy.high.is_random.any())
    np.testing.assert_array_equal(greedy.rot, greedy.push.k)
    rand = hrl.act(state.variables, jax.random.key(2), obs, 1.0, 1.0, CONFIG)
    assert bool(rand.push.is_random.all()) and bool(rand.high.is_random.all())
    rows, cols = np.asarray(rand.pixel).T
    assert np.all((rows >= 12) & (rows < 20) & (cols >= 4) & (cols < 12))  # on the block


def test_full_size_update_and_act_trace():
    """Default config (CLIP RN50, 320 x 160, 12 bins, batch 8): shapes only (eval_shape)."""
    cfg = hrl.HRLTrainConfig()
    obs = jax.ShapeDtypeStruct((8, *workspace.IMAGE_SHAPE, 6), jnp.float32)
    shapes = jax.eval_shape(dlan.DLAN(cfg.dlan).init, jax.random.key(0), obs)
    st = jax.eval_shape(lambda v: hrl.init_train_state(jax.random.key(0), cfg, jnp.zeros(obs.shape),
                                                       variables=v), shapes)
    vec = lambda dt: jax.ShapeDtypeStruct((8,), dt)  # noqa: E731
    batch = hrl.HRLBatch(obs_tm1=obs, a_high=vec(jnp.int32), push_k=vec(jnp.int32),
                         push_u=vec(jnp.int32), push_v=vec(jnp.int32), is_random_push=vec(bool),
                         r_t=vec(jnp.float32), done_t=vec(bool), obs_t=obs, weights=vec(jnp.float32))
    new, metrics, prio = jax.eval_shape(lambda s, b: hrl.update_step(s, b, 0, cfg), st, batch)
    assert prio.shape == (8,) and "train/loss" in metrics and new.step.shape == ()
    a = jax.eval_shape(lambda v, o: hrl.act(v, jax.random.key(0), o, 1.0, 0.5, cfg), st.variables, obs)
    assert a.pixel.shape == (8, 2) and a.push.k.shape == (8,) and a.q_high.shape == (8, 2)


class _Obs(NamedTuple):
    rgb: jax.Array
    height: jax.Array


class _World(NamedTuple):
    obs: _Obs
    steps: jax.Array


def test_policy_step_high_level_modes(state):
    """Who chooses push vs pick&place (``HRLConfig.high_level``): DLAN's high level, the
    implicit-greedy comparison with the option's value, or the step parity."""
    import dataclasses

    from hclm_jax.env.env import PICK_PLACE, PUSH, Action
    from hclm_jax.training import hrl_train

    rng = np.random.default_rng(0)
    height = np.zeros((B, 32, 16), np.float32)
    height[:, 12:20, 4:12] = 0.04
    world = _World(_Obs(jnp.asarray(rng.integers(0, 255, (B, 32, 16, 3)), jnp.uint8),
                        jnp.asarray(height)), jnp.arange(B, dtype=jnp.int32))
    pp = Action(primitive=jnp.int32(PICK_PLACE), p0=jnp.array([3, 4], jnp.int32),
                p1=jnp.array([5, 6], jnp.int32), rot=jnp.int32(7))

    def option(key, w):
        return pp, jnp.bool_(True)

    def step(mode, value=None, eps_high=0.0):
        cfg = dataclasses.replace(CONFIG, hrl=dataclasses.replace(CONFIG.hrl, high_level=mode))
        action, rec = hrl_train.policy_step(cfg, 1, option, value, state.variables,
                                            jax.random.key(3), world, jnp.float32(eps_high),
                                            jnp.float32(0.0))
        assert np.array_equal(rec["a_high"] == HIGH_LEVEL_PICK_PLACE,
                              np.asarray(action.primitive) == PICK_PLACE)
        return np.asarray(action.primitive)

    x = workspace.network_input(world.obs.rgb, world.obs.height)
    learned = hrl.act(state.variables, jax.random.key(0), x, 0.0, 0.0, CONFIG)
    want = np.where(np.argmax(np.asarray(learned.q_high), -1) == HIGH_LEVEL_PICK_PLACE,
                    PICK_PLACE, PUSH)
    np.testing.assert_array_equal(step("learned"), want)
    np.testing.assert_array_equal(step("alternating"), [PICK_PLACE, PUSH, PICK_PLACE, PUSH])
    q_max = np.asarray(learned.q_push_max)
    assert np.all(np.isfinite(q_max))
    # Valued options: (action, valid, value), the value compared with the push maps' maximum.
    high = lambda key, w: (pp, jnp.bool_(True), jnp.float32(q_max.max() + 1.0))  # noqa: E731
    low = lambda key, w: (pp, jnp.bool_(True), jnp.float32(q_max.min() - 1.0))  # noqa: E731
    np.testing.assert_array_equal(step("implicit-greedy", high), [PICK_PLACE] * B)
    np.testing.assert_array_equal(step("implicit-greedy", low), [PUSH] * B)
    # Exploration steps ignore the values: the same random draw as HCLM's.
    np.testing.assert_array_equal(step("implicit-greedy", low, 1.0), step("learned", None, 1.0))


def test_chunked_acting_equals_every_world(state):
    """``HRLConfig.act_chunk``: the option only on the worlds that want pick&place and the push
    maps only on greedy pushes, N worlds per pass, execute the same actions as every network
    on every world; the stored push of a pick&place (read by no loss) may differ."""
    import dataclasses

    from hclm_jax.env.env import PUSH, Action
    from hclm_jax.training import hrl_train

    rng = np.random.default_rng(1)
    height = np.zeros((B, 32, 16), np.float32)
    height[:, 12:20, 4:12] = 0.04
    world = _World(_Obs(jnp.asarray(rng.integers(0, 255, (B, 32, 16, 3)), jnp.uint8),
                        jnp.asarray(height)), jnp.arange(B, dtype=jnp.int32))

    def option(key, w):  # world 1 refuses (a fallback push); the action names its world
        p = jnp.stack([w.steps, w.steps + 1]).astype(jnp.int32)
        return (Action(primitive=jnp.int32(1), p0=p, p1=p + 2,
                       rot=jax.random.randint(key, (), 0, 36)), w.steps != 1)

    compiled = {}  # one compile per (mode, chunk); the key and the rates are arguments

    def step(mode, chunk, key, eps_high, eps_push):
        if (mode, chunk) not in compiled:
            cfg = dataclasses.replace(CONFIG, hrl=dataclasses.replace(
                CONFIG.hrl, high_level=mode, act_chunk=chunk))
            compiled[mode, chunk] = jax.jit(
                lambda k, e_high, e_push, cfg=cfg: hrl_train.policy_step(
                    cfg, 1, option, None, state.variables, k, world, e_high, e_push))
        out = compiled[mode, chunk](jax.random.key(key), jnp.float32(eps_high),
                                    jnp.float32(eps_push))
        return jax.tree.map(np.asarray, out)

    seen = set()
    for mode in ("learned", "alternating"):
        for key, eps_high, eps_push in ((0, 0.0, 0.0), (1, 0.5, 0.5), (2, 1.0, 0.3)):
            want_a, want_r = step(mode, 0, key, eps_high, eps_push)
            for chunk in (1, 3):
                a, r = step(mode, chunk, key, eps_high, eps_push)
                for name in ("primitive", "p0", "p1", "rot"):
                    np.testing.assert_array_equal(getattr(a, name), getattr(want_a, name), name)
                for name in ("a_high", "is_random_push", "fallback", "rgb", "height"):
                    np.testing.assert_array_equal(r[name], want_r[name], name)
                pushed = want_a.primitive == PUSH
                for name in ("push_k", "push_u", "push_v"):
                    np.testing.assert_array_equal(r[name][pushed], want_r[name][pushed], name)
            seen.update((int(p), bool(f), bool(x)) for p, f, x in zip(
                want_a.primitive, want_r["fallback"], want_r["is_random_push"]))
    # the cases above include pick&places, greedy and exploring pushes, and a fallback push
    assert {p for p, _, _ in seen} == {0, 1} and any(f for _, f, _ in seen)
    assert {x for p, _, x in seen if p == PUSH} == {True, False}


def test_map_needed_computes_only_needed_rows():
    """``hrl.map_needed``: needed rows get ``fn``'s values, rows never computed get zeros, and
    the number of calls is ceil(needed / chunk)."""
    x = jnp.arange(7.0)[:, None] * jnp.ones((7, 2))
    need = jnp.array([True, False, True, True, False, False, True])
    out = np.asarray(hrl.map_needed(lambda a: a * 10 + 1, need, (x,), 2))
    np.testing.assert_array_equal(out[np.asarray(need)], np.asarray(x)[np.asarray(need)] * 10 + 1)
    np.testing.assert_array_equal(out[[4, 5]], 0)  # never in a chunk with a needed row
    assert np.all(np.asarray(hrl.map_needed(lambda a: a + 1, jnp.zeros(7, bool), (x,), 3)) == 0)
    calls = []
    hrl.map_needed(lambda a: jax.debug.callback(lambda: calls.append(1)) or a, need, (x,), 3)
    jax.effects_barrier()
    assert len(calls) == 2
    # chunk >= B: one pass over every row when any row needs it (a lax.cond), else none
    every = jax.jit(lambda n: hrl.map_needed(lambda a: a * 10 + 1, n, (x,), 7))
    np.testing.assert_array_equal(np.asarray(every(need)), np.asarray(x) * 10 + 1)
    assert np.all(np.asarray(every(jnp.zeros(7, bool))) == 0)


def test_romannet_demo_push_network_updates_with_tpg():
    """The RoManNet-demo configuration (GR-ConvNet push maps, TPG square target, alternating
    high level): an update on a rewarded push changes only the push network and moves the Q of
    the executed square towards its target; ``act`` reads the same maps."""
    import dataclasses

    from hclm_jax.algorithms.hrl_config import TPG_CONFIG
    from hclm_jax.networks.grconvnet import GRConvNetConfig

    dl = dataclasses.replace(TINY, push_network="grconvnet",
                             grconvnet=GRConvNetConfig(width=4, n_residual=1))
    cfg = hrl.HRLTrainConfig(dlan=dl, hrl=dataclasses.replace(
        CONFIG.hrl, high_level="alternating", seq=TPG_CONFIG, learning_rate=1e-3))
    obs = _obs(0)
    st = hrl.init_train_state(jax.random.key(0), cfg, obs,
                              variables=fast_init(dlan.make_network(dl), obs))
    assert set(st.params) == {"push"}
    batch = make_batch(r_t=1.0, done=True)
    q0 = dlan.make_network(dl).apply(st.variables, batch.obs_tm1).q_push
    for _ in range(10):
        st, metrics, prio = hrl.update_step(st, batch, 0, cfg)
    q1 = dlan.make_network(dl).apply(st.variables, batch.obs_tm1).q_push
    u, v = int(batch.push_u[0]), int(batch.push_v[0])
    sq = (slice(None), K0, slice(u - 2, u + 3), slice(v - 2, v + 3))
    assert float(jnp.mean(jnp.abs(q1[sq] - 1.0))) < float(jnp.mean(jnp.abs(q0[sq] - 1.0)))
    assert float(metrics["train/loss_high"]) == 0.0 and bool(jnp.all(prio > 0))
    a = hrl.act(st.variables, jax.random.key(1), obs, 0.0, 0.0, cfg)
    np.testing.assert_allclose(a.q_push_max, jnp.max(jnp.where(dlan.valid_push_mask(dl), q1, -jnp.inf),
                                                    axis=(1, 2, 3)), rtol=1e-5)


# Every push map of every transition, in one batched pass: the reference of the two tests below.
FULL = hrl.HRLTrainConfig(dlan=TINY, hrl=dataclasses.replace(
    CONFIG.hrl, online_rotations="all", push_maps="batch"))


def test_touched_rotations_give_the_full_loss_gradient_and_priorities(state, loss_grad):
    """``online_rotations="touched"`` (3 of 12 bins online) equals the full computation."""
    base = make_batch(r_t=0.75)
    bins = jnp.array([0, 11, K0, 6], jnp.int32)  # wrap-around at both ends, and two others
    u, v, _ = jax.vmap(lambda k: dlan.image_to_map_pixel(16, 8, k, TINY))(bins)
    batch = base.replace(push_k=bins, push_u=u.astype(jnp.int32), push_v=v.astype(jnp.int32),
                          a_high=jnp.array([0, 0, 1, 0], jnp.int32),
                          r_t=jnp.array([0.75, 0.0, 1.0, -0.5], jnp.float32),
                          is_random_push=jnp.array([False, True, False, False]))
    assert CONFIG.hrl.online_rotations == "touched" and CONFIG.hrl.push_maps == "batch"
    out = {}
    for name, cfg in (("touched", CONFIG), ("all", FULL)):
        out[name] = loss_grad(state.params, state.target_params, state.batch_stats, batch,
                              jnp.int32(3), config=cfg)
    (g_t, aux_t), (g_a, aux_a) = out["touched"], out["all"]
    assert _max_abs(g_a) > 0
    for a, b in zip(jax.tree_util.tree_leaves(g_t), jax.tree_util.tree_leaves(g_a)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6 * _max_abs(g_a))
    for key in ("priorities", "loss_push", "loss_high", "td_push", "td_high", "q_high"):
        np.testing.assert_allclose(np.asarray(aux_t[key]), np.asarray(aux_a[key]), rtol=1e-5, atol=1e-6)
    assert float(aux_t["loss_push"]) > 0


def _same_loss_gradient_priorities(state, loss_grad, batch, config, reference):
    """Assert that ``config``'s loss gradient and aux equal ``reference``'s on ``batch`` (both
    losses non-zero, push-branch gradients too); returns ``config``'s aux."""
    g, aux = loss_grad(state.params, state.target_params, state.batch_stats, batch,
                       jnp.int32(3), config=config)
    g_ref, aux_ref = loss_grad(state.params, state.target_params, state.batch_stats, batch,
                               jnp.int32(3), config=reference)
    assert _max_abs(g_ref) > 0 and _max_abs(_push_only(g_ref)) > 0
    for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(g_ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4,
                                   atol=1e-6 * _max_abs(g_ref))
    for key in ("priorities", "loss_push", "loss_high", "td_push", "td_high", "q_high", "gate"):
        np.testing.assert_allclose(np.asarray(aux[key]), np.asarray(aux_ref[key]), rtol=1e-5,
                                   atol=1e-6)
    assert float(aux["loss_push"]) > 0 and float(aux["loss_high"]) > 0
    return aux


@pytest.mark.slow  # the lax.map update's compile, about 1.5 min; a non-default mode (CI time, session 24)
def test_push_maps_of_push_transitions_only_give_the_batched_loss_gradient_and_priorities(
        state, loss_grad):
    """``push_maps="push-transitions"`` (an option: transitions in turn, pick&place
    ones on the high-level head alone; with ``online_rotations="touched"``) equals one batched pass over
    every map of every transition, with push and pick&place transitions mixed in the batch."""
    base = make_batch(r_t=0.75)
    batch = base.replace(a_high=jnp.array([1, 0, 1, 0], jnp.int32),
                         r_t=jnp.array([1.0, 0.75, -1.0, 0.0], jnp.float32),
                         done_t=jnp.array([False, False, True, False]),
                         is_random_push=jnp.array([False, False, False, True]))
    batched = FULL  # compiled once for both tests (the module's jitted loss_grad)
    per_push = dataclasses.replace(CONFIG, hrl=dataclasses.replace(CONFIG.hrl,
                                                                   push_maps="push-transitions"))
    aux_p = _same_loss_gradient_priorities(state, loss_grad, batch, per_push, batched)
    np.testing.assert_array_equal(np.asarray(aux_p["has_maps"]), [False, True, False, True])


def test_run_needed_computes_only_the_needed_chunks_and_differentiates():
    """``hrl.run_needed``: needed rows first, a chunk with no needed row is not computed (its
    rows stay 0), and the gradient is that of the rows computed."""
    x = jnp.arange(1.0, 6.0)[:, None] * jnp.ones((5, 3))
    need = jnp.array([False, True, False, False, True])

    def total(scale):
        out = hrl.run_needed(lambda a: scale * a ** 2, need, (x,), chunk=2)
        return jnp.sum(out), out

    (value, out), grad = jax.value_and_grad(total, has_aux=True)(jnp.float32(2.0))
    # rows 1 and 4 (needed) form chunk one; rows 0 and 2 chunk two (skipped); row 3 chunk three
    np.testing.assert_allclose(out[:, 0], [0.0, 8.0, 0.0, 0.0, 50.0])
    np.testing.assert_allclose(float(grad), (4.0 + 25.0) * 3)
    assert float(value) == pytest.approx(2.0 * (4.0 + 25.0) * 3)
    one = hrl.run_needed(lambda a: a + 1.0, need, (x,), chunk=8)  # one pass: every row or none
    np.testing.assert_allclose(one, x + 1.0)
    none = hrl.run_needed(lambda a: a + 1.0, jnp.zeros(5, bool), (x,), chunk=2)
    np.testing.assert_allclose(none, 0.0)


def test_needed_push_maps_give_the_full_loss_gradient_and_priorities(state, loss_grad):
    """``push_maps="needed"`` (online maps for push transitions, target maps for the pushes
    that bootstrap, 2 rows per pass) equals every map of every transition in one pass, on a
    batch that mixes a bootstrapping push, a failed push, a push that ends the episode and a
    pick&place."""
    base = make_batch(r_t=0.75)
    batch = base.replace(a_high=jnp.array([1, 0, 0, 0], jnp.int32),
                         r_t=jnp.array([1.0, 0.0, 0.75, 0.75], jnp.float32),
                         done_t=jnp.array([False, False, True, False]),
                         is_random_push=jnp.array([False, True, False, False]))
    needed = dataclasses.replace(CONFIG, hrl=dataclasses.replace(CONFIG.hrl, push_maps="needed",
                                                                 update_chunk=2))
    aux_n = _same_loss_gradient_priorities(state, loss_grad, batch, needed, FULL)
    np.testing.assert_array_equal(np.asarray(aux_n["has_maps"]), [False, True, True, True])


def test_flat_adam_gives_dlan_the_per_leaf_adams_update(state):
    """``HRLConfig.flat_optimizer``: two updates from the same state give the per-leaf Adam's
    parameters (the optimizer state is one (mu, nu) pair of vectors instead of one per leaf)."""
    flat_config = dataclasses.replace(CONFIG, hrl=dataclasses.replace(CONFIG.hrl,
                                                                      flat_optimizer=True))
    flat = state.replace(opt_state=hrl.make_optimizer(flat_config, state.params).init(state.params))
    per_leaf = state
    step = jax.jit(hrl.update_step, static_argnames="config")
    for seed in (0, 1):
        batch = make_batch(r_t=1.0, seed=seed)
        per_leaf = step(per_leaf, batch, 0, config=CONFIG)[0]
        flat = step(flat, batch, 0, config=flat_config)[0]
    assert len(jax.tree_util.tree_leaves(flat.opt_state)) < len(
        jax.tree_util.tree_leaves(per_leaf.opt_state)) // 4
    moved = 0
    for a, b, a0 in zip(jax.tree_util.tree_leaves(per_leaf.params),
                        jax.tree_util.tree_leaves(flat.params),
                        jax.tree_util.tree_leaves(state.params)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
        moved += not np.array_equal(np.asarray(a), np.asarray(a0))
    assert moved > 0
