"""Targets and losses of HCLM's HRL against hand-computed values (paper sections IV-D to IV-F)."""
import dataclasses
import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace
from hclm_jax.algorithms import q_targets as qt
from hclm_jax.env.reward import stp_reward
from hclm_jax.networks import push_frame
from hclm_jax.algorithms.hrl_config import (HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH, HRLConfig,
                                            ReplayConfig, SEQConfig)

I = jnp.int32
F = jnp.float32


@functools.partial(jax.jit, static_argnums=(6, 7, 8))
def _seq_jit(k, u, v, r, max_q, done, shape, gamma, config):
    return qt.seq_target(k, u, v, r, max_q, done, map_shape=shape, gamma=gamma, config=config)


_to_map = jax.jit(push_frame.image_to_push_map, static_argnums=(3, 4))
_to_image = jax.jit(push_frame.push_map_to_image, static_argnums=(3, 4))


def _seq(k, u, v, r, max_q, done, shape, gamma, config):
    return _seq_jit(I(k), I(u), I(v), F(r), F(max_q), jnp.bool_(done), shape, gamma, config)


# ------------------------------------------------------------------------------------------ Huber

def test_huber_values():
    x = jnp.array([0.0, 0.5, -1.0, 2.0, -3.0])
    np.testing.assert_allclose(qt.huber_loss(x, 1.0), [0.0, 0.125, 0.5, 1.5, 2.5], rtol=1e-6)
    np.testing.assert_allclose(qt.huber_loss(x, 2.0), [0.0, 0.125, 0.5, 2.0, 4.0], rtol=1e-6)
    grad = jax.vmap(jax.grad(lambda e: qt.huber_loss(e, 1.0)))(x)
    np.testing.assert_allclose(grad, [0.0, 0.5, -1.0, 1.0, -1.0])


# ------------------------------------------------------------------------------------------ STP

@pytest.mark.parametrize("p_tm1,p_t,is_push,success,expected", [
    (0.5, 0.25, True, True, -0.25),    # regress: the progress change, whatever the action did
    (0.5, 0.0, False, True, -0.5),
    (0.0, 0.0, True, True, 0.75),      # successful push: W(push) = 0.75
    (0.0, 0.0, True, False, 0.0),      # failed push
    (0.0, 0.5, False, True, 1.0),      # successful pick&place: W = 1
    (0.5, 0.5, False, False, 0.0),     # failed pick&place
])
def test_stp_reward_cases(p_tm1, p_t, is_push, success, expected):
    r = stp_reward(F(p_tm1), F(p_t), jnp.bool_(is_push), jnp.bool_(success))
    assert r.dtype == jnp.float32
    np.testing.assert_allclose(r, expected, rtol=1e-6)


# ------------------------------------------------------------------------------------------ high level

def test_high_level_target_and_loss():
    q_t = jnp.array([0.4, 0.8])
    q_tm1 = jnp.array([0.3, 2.9])
    gamma = 0.5
    # R > 0: bootstrap with max Q(o_t) = 0.8; R <= 0 or done: no bootstrap.
    np.testing.assert_allclose(qt.high_level_target(F(0.75), jnp.bool_(False), q_t, gamma), 1.15,
                               rtol=1e-6)
    np.testing.assert_allclose(qt.high_level_target(F(0.0), jnp.bool_(False), q_t, gamma), 0.0)
    np.testing.assert_allclose(qt.high_level_target(F(-0.5), jnp.bool_(False), q_t, gamma), -0.5)
    np.testing.assert_allclose(qt.high_level_target(F(1.0), jnp.bool_(True), q_t, gamma), 1.0)
    td = qt.high_level_td_error(q_tm1, I(HIGH_LEVEL_PUSH), F(0.75), jnp.bool_(False), q_t, gamma)
    np.testing.assert_allclose(td, 0.3 - 1.15, rtol=1e-6)
    td = qt.high_level_td_error(q_tm1, I(HIGH_LEVEL_PICK_PLACE), F(1.0), jnp.bool_(True), q_t, gamma)
    np.testing.assert_allclose(td, 1.9, rtol=1e-6)
    loss = qt.high_level_loss(q_tm1, I(HIGH_LEVEL_PICK_PLACE), F(1.0), jnp.bool_(True), q_t, F(1.0),
                              gamma)
    np.testing.assert_allclose(loss, 1.9 - 0.5, rtol=1e-6)  # linear part of Huber, delta 1
    gated = qt.high_level_loss(q_tm1, I(HIGH_LEVEL_PUSH), F(0.0), jnp.bool_(False), q_t, F(0.0), gamma)
    assert float(gated) == 0.0
    # Gradient flows into Q(o_tm1, a) only, never through the target.
    g_tm1, g_t = jax.grad(
        lambda a, b: qt.high_level_loss(a, I(HIGH_LEVEL_PUSH), F(0.75), jnp.bool_(False), b, F(1.0),
                                        gamma),
        argnums=(0, 1))(q_tm1, q_t)
    np.testing.assert_allclose(g_tm1, [0.3 - 1.15, 0.0], rtol=1e-6)
    np.testing.assert_allclose(g_t, [0.0, 0.0])


def test_pick_place_failure_bootstrap_target():
    """always_bootstrap takes eta = 1 (ours, off by default); done still stops the bootstrap."""
    q_t = jnp.array([0.4, 0.8])
    gamma = 0.5
    on, off = jnp.bool_(True), jnp.bool_(False)
    np.testing.assert_allclose(qt.high_level_target(F(0.0), off, q_t, gamma, on), 0.4, rtol=1e-6)
    np.testing.assert_allclose(qt.high_level_target(F(-0.5), off, q_t, gamma, on), -0.1, rtol=1e-6)
    np.testing.assert_allclose(qt.high_level_target(F(0.75), off, q_t, gamma, on), 1.15, rtol=1e-6)
    np.testing.assert_allclose(qt.high_level_target(F(0.0), jnp.bool_(True), q_t, gamma, on), 0.0)
    np.testing.assert_allclose(qt.high_level_target(F(0.0), off, q_t, gamma, off), 0.0)
    q_tm1 = jnp.array([0.3, 0.9])
    td = qt.high_level_td_error(q_tm1, I(HIGH_LEVEL_PICK_PLACE), F(0.0), off, q_t, gamma, on)
    np.testing.assert_allclose(td, 0.9 - 0.4, rtol=1e-6)


def test_pick_place_failure_bootstrap_reaches_only_pick_place_transitions():
    """HRLConfig.pick_place_failure_bootstrap changes the high-level loss of a failed, non-final
    pick&place and of nothing else (push transitions, the push loss, final steps)."""
    from hclm_jax.algorithms import hrl
    from hclm_jax.networks import dlan

    cfg = hrl.HRLTrainConfig(dlan=dlan.DLANConfig(image_shape=(32, 16), n_rotations=4))
    on = dataclasses.replace(cfg, hrl=dataclasses.replace(cfg.hrl, pick_place_failure_bootstrap=True))
    k, s, _ = cfg.dlan.map_shape
    rng = np.random.default_rng(0)
    q_push_tm1, q_push_t = (jnp.asarray(rng.normal(size=(k, s, s)), jnp.float32) for _ in range(2))
    q_high_tm1, q_high_t = jnp.array([0.3, 0.2]), jnp.array([0.6, 0.1])
    valid = jnp.ones((k, s, s), bool)

    def terms(config, a_high, r, done):
        return hrl._transition_terms(q_push_tm1, q_high_tm1, q_push_t, q_high_t, I(1), I(s // 2),
                                     I(s // 2), I(a_high), jnp.bool_(False), F(r),
                                     jnp.bool_(done), I(0), valid=valid, config=config)

    for a_high, r, done in itertools.product((HIGH_LEVEL_PUSH, HIGH_LEVEL_PICK_PLACE),
                                             (0.0, 0.75), (False, True)):
        t_off, t_on = terms(cfg, a_high, r, done), terms(on, a_high, r, done)
        changed = a_high == HIGH_LEVEL_PICK_PLACE and r == 0.0 and not done
        np.testing.assert_allclose(t_on[0], t_off[0])  # push loss never changes
        if changed:  # y = 0 + 0.5 * max(0.6, 0.1) = 0.3 instead of 0
            np.testing.assert_allclose(t_on[3], 0.2 - 0.3, rtol=1e-6)
            np.testing.assert_allclose(t_off[3], 0.2, rtol=1e-6)
        else:
            np.testing.assert_allclose(t_on[1], t_off[1])
            np.testing.assert_allclose(t_on[3], t_off[3])


def test_tsus_gate_truth_table():
    tau = 3
    for before, random_push, positive, is_push in itertools.product([True, False], repeat=4):
        epoch = 1 if before else 3  # n < tau vs n >= tau (n == tau is already stage two)
        reward = 0.75 if positive else 0.0
        gate = qt.tsus_gate(I(epoch), I(tau), jnp.bool_(is_push), jnp.bool_(random_push), F(reward))
        if not is_push:
            expected = 1.0                                   # pick&place always updates
        elif before:
            expected = float(positive)                       # u(r)
        else:
            expected = float(positive or not random_push)    # u(r) or Psi(a)
        assert gate.dtype == jnp.float32
        assert float(gate) == expected, (before, random_push, positive, is_push)
    # A negative reward is not a success.
    assert float(qt.tsus_gate(I(0), I(tau), jnp.bool_(True), jnp.bool_(False), F(-0.5))) == 0.0
    assert float(qt.tsus_gate(I(5), I(tau), jnp.bool_(True), jnp.bool_(True), F(-0.5))) == 0.0


# ------------------------------------------------------------------------------------------ geometry

def test_push_frame_geometry():
    shape = (9, 9)
    # Bin 1 of 4 is a push towards world +y (= +u). In map 1 it must run along +v.
    u0, v0 = jnp.array([2, 3]), jnp.array([4, 4])  # two image pixels, the second one step along +u
    uk, vk, inside = _to_map(u0, v0, I(1), 4, shape)
    assert bool(jnp.all(inside))
    assert int(uk[1] - uk[0]) == 0 and int(vk[1] - vk[0]) == 1
    # Exact 90 degree case by hand: centre (4, 4); image (2, 4) is 2 below the centre in u,
    # rotating by -90 deg (CW in the world view) takes (dx, dy) = (0, -2) to (-2, 0).
    assert (int(uk[0]), int(vk[0])) == (4, 2)
    # The same as moving image content with numpy: a -90 deg world rotation is np.rot90(k=1)
    # (counter-clockwise as displayed with row 0 at the top, which mirrors world y).
    img = np.zeros(shape)
    img[2, 7] = 1.0
    hot = np.argwhere(np.rot90(img, k=1))[0]
    uk, vk, _ = _to_map(I(2), I(7), I(1), 4, shape)
    assert (int(uk), int(vk)) == tuple(hot)
    # For K = 12 each bin's world direction maps to +v of its map: a start point and the point
    # 3 pixels along the push differ by (0, +3) in the map.
    k = jnp.arange(12, dtype=jnp.int32)
    theta = np.asarray(workspace.bin_to_angle(np.arange(12), 12))
    angle = push_frame.push_frame_angle(k, 12)
    a = push_frame.rotate_pixel(jnp.full(12, 4.0), jnp.full(12, 4.0), angle, shape)
    b = push_frame.rotate_pixel(4.0 + 3.0 * np.sin(theta), 4.0 + 3.0 * np.cos(theta), angle, shape)
    np.testing.assert_allclose(b[0] - a[0], 0.0, atol=1e-5)
    np.testing.assert_allclose(b[1] - a[1], 3.0, atol=1e-5)
    # Round trip image -> map -> image on the pixels that stay inside (non-square too).
    for shape in [(9, 9), (10, 6)]:
        uu, vv = jnp.meshgrid(jnp.arange(shape[0]), jnp.arange(shape[1]), indexing="ij")
        k = jnp.arange(4, dtype=jnp.int32)[:, None, None]
        uk, vk, inside = _to_map(uu, vv, k, 4, shape)
        ub, vb, back_inside = _to_image(uk, vk, k, 4, shape)
        ok = inside & back_inside
        assert bool(jnp.all(jnp.where(ok, (ub == uu) & (vb == vv), True)))
        assert bool(jnp.all(ok.sum(axis=(1, 2)) > 0))


# ------------------------------------------------------------------------------------------ SEQ

def _hand_weights(r, norm=1.0):
    """R * Filter on the 3 x 3 region of k_x = 2, k_y = 1, sigma_x = sigma_y = 1, by hand.

    Rows dy = -1, 0, 1; columns dx = -2, -1, 0 (the anchor is the right-middle cell).
    """
    e = math.exp
    return r * norm * np.array([
        [e(-2.0 - 0.5), e(-0.5 - 0.5), e(-0.5)],
        [e(-2.0), e(-0.5), 1.0],
        [e(-2.0 - 0.5), e(-0.5 - 0.5), e(-0.5)],
    ])


SMALL = SEQConfig(sigma_x=1.0, sigma_y=1.0, k_x=2, k_y=1, kappa=0.5)


@pytest.mark.parametrize("normalisation,norm", [("peak1", 1.0), ("paper", 1.0 / (2.0 * math.pi))])
def test_seq_target_hand_computed_k4(normalisation, norm):
    config = dataclasses.replace(SMALL, normalisation=normalisation)
    r, max_q, gamma = 0.75, 2.0, 0.5
    boot = gamma * max_q  # eta = 1 because r > 0
    target, mask = _seq(0, 4, 6, r, max_q, False, (4, 9, 9), gamma, config)
    y = _hand_weights(r, norm) + boot
    expected_t = np.zeros((4, 9, 9))
    expected_m = np.zeros((4, 9, 9))
    # Map 0 (executed): anchor (4, 6), rows 3..5, columns 4..6.
    expected_t[0, 3:6, 4:7] = y
    expected_m[0, 3:6, 4:7] = 1
    # Map 1 (next): the anchor rotated by -90 deg about (4, 4): (dx, dy) = (2, 0) -> (0, -2),
    # i.e. pixel (2, 4); rows 1..3, columns 2..4; kappa * Y.
    expected_t[1, 1:4, 2:5] = 0.5 * y
    expected_m[1, 1:4, 2:5] = 1
    # Map 3 (previous, wraps 0 -> K - 1): rotated by +90 deg: (2, 0) -> (0, 2), pixel (6, 4).
    expected_t[3, 5:8, 2:5] = 0.5 * y
    expected_m[3, 5:8, 2:5] = 1
    # Map 2: no loss.
    np.testing.assert_allclose(target, expected_t, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(mask, expected_m)
    assert float(target[0, 4, 6]) == pytest.approx(r * norm + boot, rel=1e-6)


def test_seq_target_wraps_last_bin_and_clips_at_border():
    r, gamma = 1.0, 0.5
    # Executed bin 3 of 4 (next wraps to 0) at pixel (0, 1): the region would be rows -1..1,
    # columns -1..1, clipped to rows 0..1, columns 0..1.
    target, mask = _seq(3, 0, 1, r, 0.0, False, (4, 9, 9), gamma, SMALL)
    w = _hand_weights(r)
    np.testing.assert_allclose(target[3, 0:2, 0:2], w[1:3, 1:3], rtol=1e-6)
    assert float(mask[3].sum()) == 4
    # Next bin 0: anchor rotated by -90 deg: (dx, dy) = (-3, -4) -> (-4, 3), pixel (7, 0):
    # rows 6..8, only column 0 (columns -2..0 clipped).
    np.testing.assert_allclose(target[0, 6:9, 0], 0.5 * w[:, 2], rtol=1e-6)
    assert float(mask[0].sum()) == 3
    # Previous bin 2: rotated by +90 deg: (-3, -4) -> (4, -3), pixel (1, 8): rows 0..2, columns 6..8.
    np.testing.assert_allclose(target[2, 0:3, 6:9], 0.5 * w, rtol=1e-6)
    assert float(mask[2].sum()) == 9
    assert float(mask[1].sum()) == 0


def test_seq_target_no_bootstrap_when_not_rewarded_or_done():
    config = SMALL
    # R = 0: eta = 0, the region is pinned to 0.
    target, mask = _seq(1, 4, 4, 0.0, 5.0, False, (4, 9, 9), 0.5, config)
    assert float(jnp.abs(target).max()) == 0.0 and float(mask.sum()) == 27
    # R < 0: only R * Filter.
    target, _ = _seq(1, 4, 4, -0.5, 5.0, False, (4, 9, 9), 0.5, config)
    np.testing.assert_allclose(target[1, 3:6, 2:5], _hand_weights(-0.5), rtol=1e-6)
    # Done: no bootstrap even with R > 0.
    target, _ = _seq(1, 4, 4, 1.0, 5.0, True, (4, 9, 9), 0.5, config)
    np.testing.assert_allclose(target[1, 3:6, 2:5], _hand_weights(1.0), rtol=1e-6)


def test_seq_target_k12_neighbours_and_vmap():
    config = SMALL
    shape = (12, 9, 9)
    batch = dict(k=jnp.array([0, 11, 5], jnp.int32), u=jnp.array([4, 4, 2], jnp.int32),
                 v=jnp.array([4, 4, 6], jnp.int32), r=jnp.array([0.75, 1.0, 0.75], jnp.float32),
                 q=jnp.array([1.0, 0.0, 0.2], jnp.float32), d=jnp.array([False, False, True]))
    fn = jax.jit(jax.vmap(lambda k, u, v, r, q, d: qt.seq_target(
        k, u, v, r, q, d, map_shape=shape, gamma=0.5, config=config)))
    target, mask = fn(batch["k"], batch["u"], batch["v"], batch["r"], batch["q"], batch["d"])
    assert target.shape == mask.shape == (3,) + shape
    used = np.asarray(mask.sum(axis=(2, 3)) > 0)
    expected_used = np.zeros((3, 12), bool)
    for i, (k, nxt, prv) in enumerate([(0, 1, 11), (11, 0, 10), (5, 6, 4)]):
        expected_used[i, [k, nxt, prv]] = True
    np.testing.assert_array_equal(used, expected_used)
    # The centre pixel is fixed by every rotation, so neighbours share the executed region.
    np.testing.assert_array_equal(mask[0, 1], mask[0, 0])
    np.testing.assert_allclose(target[0, 11], 0.5 * target[0, 0], rtol=1e-6)
    # Off-centre pixel in bin 5: neighbour anchors are the executed pixel rotated by -+30 deg.
    for nb, sign in [(6, 1), (4, -1)]:
        au, av = push_frame.rotate_pixel(2, 6, -sign * math.pi / 6, (9, 9))
        au, av = int(np.floor(float(au) + 0.5)), int(np.floor(float(av) + 0.5))
        assert float(mask[2, nb, au, av]) == 1.0
        assert float(target[2, nb, au, av]) == pytest.approx(0.5 * 0.75, rel=1e-6)  # done: no bootstrap
        assert float(mask[2, nb].sum()) == 9


def test_push_loss_masked_mean_and_gradient():
    config = SMALL
    target, mask = _seq(0, 4, 6, 1.0, 0.0, False, (4, 9, 9), 0.5, config)
    q = jnp.zeros((4, 9, 9))
    n = float(mask.sum())
    expected = float(jnp.sum(qt.huber_loss(target) * mask)) / n
    assert float(qt.push_loss(q, target, mask, jnp.bool_(True))) == pytest.approx(expected, rel=1e-6)
    assert float(qt.push_loss(q, target, mask, jnp.bool_(False))) == 0.0  # X(pick&place) = 0
    grad = jax.grad(lambda qq: qt.push_loss(qq, target, mask, jnp.bool_(True)))(q)
    np.testing.assert_allclose(grad, -target * mask / n, rtol=1e-5, atol=1e-8)  # |delta| < 1
    td = qt.push_td_error(q + 0.25, target, I(0), I(4), I(6))
    assert float(td) == pytest.approx(0.25 - 1.0, rel=1e-6)


# ------------------------------------------------------------------------------------------ config

def test_config_defaults_and_validation():
    c = HRLConfig()
    assert c.seq.normalisation == "peak1"
    assert (c.exploration.push_epsilon_start, c.exploration.push_epsilon_end) == (0.5, 0.1)
    assert c.exploration.high_level_epsilon_train == 1.0
    assert (c.push_reward_weight, c.pick_place_reward_weight) == (0.75, 1.0)
    hash(c)  # usable as a static jit argument
    with pytest.raises(ValueError, match="normalisation"):
        SEQConfig(normalisation="unit")
    with pytest.raises(ValueError, match="k_x"):
        SEQConfig(k_x=-1)
    with pytest.raises(ValueError, match="gamma"):
        HRLConfig(gamma=1.0)
    with pytest.raises(ValueError, match="min_size"):
        ReplayConfig(buffer_size=10, min_size=20)


def test_no_seq_ablation_updates_the_executed_pixel_only():
    """``HRLConfig(use_seq=False)``: one-pixel region, no neighbouring bins: a plain DQN target."""
    from hclm_jax.algorithms.hrl_config import HRLConfig

    seq = HRLConfig(use_seq=False).effective_seq
    assert (seq.k_x, seq.k_y, seq.kappa) == (0, 0, 0.0)
    assert HRLConfig().effective_seq == HRLConfig().seq
    target, mask = qt.seq_target(jnp.int32(11), jnp.int32(5), jnp.int32(6), jnp.float32(0.75),
                                 jnp.float32(0.4), jnp.bool_(False), map_shape=(12, 16, 16),
                                 gamma=0.5, config=seq)
    assert float(mask.sum()) == 1.0 and float(mask[11, 5, 6]) == 1.0
    np.testing.assert_allclose(float(target[11, 5, 6]), 0.75 + 0.5 * 0.4, rtol=1e-6)
    assert float(jnp.abs(target).sum()) == pytest.approx(0.95, rel=1e-6)


def test_tpg_square_region_has_the_executed_pixels_target_everywhere():
    """RoManNet's TPG (``region="square"``, ``TPG_CONFIG``): the square |x|, |y| <= 2 centred on
    the executed pixel of the executed bin only, each pixel with target r + gamma eta max Q;
    clipped at the map border."""
    from hclm_jax.algorithms.hrl_config import TPG_CONFIG

    target, mask = qt.seq_target(jnp.int32(4), jnp.int32(7), jnp.int32(1), jnp.float32(0.75),
                                 jnp.float32(0.4), jnp.bool_(False), map_shape=(12, 16, 16),
                                 gamma=0.5, config=TPG_CONFIG)
    want = np.zeros((12, 16, 16))
    want[4, 5:10, 0:4] = 1.0  # rows 7 +- 2, columns 1 +- 2 clipped to 0..3
    np.testing.assert_array_equal(mask, want)
    np.testing.assert_allclose(target, want * (0.75 + 0.5 * 0.4), rtol=1e-6)
    with pytest.raises(ValueError, match="region"):
        dataclasses.replace(TPG_CONFIG, region="circle")
