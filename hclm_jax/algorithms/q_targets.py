"""HCLM's Q-learning targets and losses as pure functions of one transition (rlax style).

Paper sections IV-E (SEQ) and IV-F (high-level target, TSUS, Huber loss).
Every function takes ONE transition (``_tm1`` = the step acted in, ``_t`` = the next step) and
returns unbatched values; callers ``jax.vmap`` over the batch. Targets are wrapped in
``jax.lax.stop_gradient``. Shapes are checked with chex when traced.

SEQ's region in the push maps
-----------------------------
The push maps' frames (which image pixel each map pixel shows) are defined in
``hclm_jax.networks.push_frame``, beside the network that computes the maps.

In map k the SEQ region of the executed pixel (u, v) is the axis-aligned rectangle
``rows u - k_y .. u + k_y, columns v - k_x .. v`` (x in [-k_x, 0] is the column offset, behind the
push; y is the row offset), clipped to the map. The neighbouring bins k - 1 and k + 1 (mod K,
so 0 and K - 1 are neighbours) evaluate a hypothetical push from the same start point in their
own direction: their rectangle is the same shape, placed behind the pixel of map k +- 1 that
shows the same image point (the executed map-k pixel rotated about the centre by -2 pi / K for
bin k + 1 and by +2 pi / K for bin k - 1, rounded to the nearest pixel). The paper writes
delta_t^u on the same pixels of [Q_prev, Q, Q_next], i.e. maps in one common frame; in rotated
frames, "the same start point" is the reading that keeps that meaning.
"""
from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp

from hclm_jax.algorithms.hrl_config import SEQConfig
from hclm_jax.networks.push_frame import rotate_pixel, round_half_up

Array = jax.Array


def huber_loss(x: Array, delta: float = 1.0) -> Array:
    """Elementwise Huber loss H (paper section IV-F).

    ``0.5 x^2`` if ``|x| <= delta``, else ``delta (|x| - delta / 2)``.

    Args:
      x: TD errors, any shape.
      delta: threshold between the quadratic and the linear part (> 0).
    Returns:
      Array of x's shape.
    """
    abs_x = jnp.abs(x)
    quadratic = jnp.minimum(abs_x, delta)
    linear = abs_x - quadratic
    return 0.5 * quadratic**2 + delta * linear


def reward_gate(r_t: Array) -> Array:
    """eta of eqs. Y_t^u and y_t^H (also the step u(r) of TSUS): 1.0 if r_t > 0 else 0.0, float32 []."""
    return (jnp.asarray(r_t) > 0).astype(jnp.float32)


def bootstrap_weight(r_t: Array, done_t: Array, gamma: float) -> Array:
    """gamma * eta * (1 - done), float32 []: weight of max Q(o_t, .) in both targets."""
    return gamma * reward_gate(r_t) * (1.0 - jnp.asarray(done_t, jnp.float32))


# ---------------------------------------------------------------------------------------------
# High level (paper section IV-F, eqs. y_t^H, delta_t^H, L_t^H, P).
# ---------------------------------------------------------------------------------------------


def high_level_target(r_t: Array, done_t: Array, q_t: Array, gamma: float,
                      always_bootstrap: Array = False) -> Array:
    """y_t^H = R_t + gamma * eta * (1 - done_t) * max_a' Q_H(o_t, a') (paper eq. y_t^H).

    Args:
      r_t: [] reward of the transition.
      done_t: [] bool, o_t is terminal (success, max steps or failure).
      q_t: [A] high-level Q values of the next observation (target network), A = 2.
      gamma: discount.
      always_bootstrap: [] bool, take eta = 1 for this transition (ours, off by default: see
        ``HRLConfig.pick_place_failure_bootstrap``); done_t still stops the bootstrap.
    Returns:
      [] float32 target, gradient stopped.
    """
    chex.assert_rank([r_t, done_t, q_t], [0, 0, 1])
    weight = jnp.where(always_bootstrap,
                       gamma * (1.0 - jnp.asarray(done_t, jnp.float32)),
                       bootstrap_weight(r_t, done_t, gamma))
    target = jnp.asarray(r_t, jnp.float32) + weight * jnp.max(q_t)
    return jax.lax.stop_gradient(target)


def high_level_td_error(q_tm1: Array, a_tm1: Array, r_t: Array, done_t: Array, q_t: Array,
                        gamma: float, always_bootstrap: Array = False) -> Array:
    """delta_t^H = Q_H(o_tm1, a_tm1) - y_t^H (paper eq. delta_t^H).

    Args:
      q_tm1: [A] high-level Q values of o_tm1 (online network).
      a_tm1: [] int high-level action taken (``HIGH_LEVEL_PUSH`` or ``HIGH_LEVEL_PICK_PLACE``).
      r_t, done_t, q_t, gamma, always_bootstrap: as in ``high_level_target``.
    Returns:
      [] float32 TD error.
    """
    chex.assert_rank([q_tm1, a_tm1], [1, 0])
    chex.assert_equal_shape([q_tm1, q_t])
    return q_tm1[a_tm1] - high_level_target(r_t, done_t, q_t, gamma, always_bootstrap)


def tsus_gate(epoch: Array, tau: Array, is_push: Array, random_push: Array, reward: Array) -> Array:
    """Two-Stage Update Scheme weight of the high-level loss (paper eq. P(a_t, r_t, n)).

    Pick&place transitions always update the high level (1.0). For a push:
    ``P = u(r)`` while ``epoch < tau`` (only successful pushes), else ``u(r) or not random_push``
    (every greedy push, and random pushes only when successful); u(r) = [r > 0].

    Args:
      epoch: [] int, current 0-based training epoch n.
      tau: [] int, TSUS threshold.
      is_push: [] bool, the high-level action was push.
      random_push: [] bool, the push pixel/angle was chosen by exploration (Psi(a) = 0).
      reward: [] reward r_t.
    Returns:
      [] float32 in {0, 1}.
    """
    chex.assert_rank([epoch, tau, is_push, random_push, reward], 0)
    success = jnp.asarray(reward) > 0
    push_gate = jnp.where(epoch < tau, success, success | jnp.logical_not(random_push))
    return jnp.where(is_push, push_gate, True).astype(jnp.float32)


def high_level_loss(q_tm1: Array, a_tm1: Array, r_t: Array, done_t: Array, q_t: Array,
                    gate: Array, gamma: float, huber_delta: float = 1.0,
                    always_bootstrap: Array = False) -> Array:
    """L_t^H = gate * H(delta_t^H) (paper eq. L_t^H); ``gate`` is ``tsus_gate`` (1 for pick&place).

    Args:
      q_tm1, a_tm1, r_t, done_t, q_t, gamma, always_bootstrap: as in ``high_level_td_error``.
      gate: [] float weight in {0, 1}.
      huber_delta: Huber threshold.
    Returns:
      [] float32 loss (before importance weighting).
    """
    chex.assert_rank(gate, 0)
    td = high_level_td_error(q_tm1, a_tm1, r_t, done_t, q_t, gamma, always_bootstrap)
    return jnp.where(gate > 0, gate * huber_loss(td, huber_delta), 0.0)


# ---------------------------------------------------------------------------------------------
# Push-map geometry (see the module docstring).
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# SEQ push target (paper section IV-E, eqs. Filter, Y_t^u, delta_t^u) and the push loss.
# ---------------------------------------------------------------------------------------------


def seq_filter(dx: Array, dy: Array, config: SEQConfig) -> Array:
    """SEQ's anisotropic Gaussian (paper eq. Filter) at pixel offsets (dx along the push, dy across).

    ``exp(-dx^2 / 2 sigma_x^2 - dy^2 / 2 sigma_y^2)``, times ``1 / (2 pi sigma_x sigma_y)`` when
    ``config.normalisation == "paper"``. No region test here. float32, broadcast shape.
    """
    dx = jnp.asarray(dx, jnp.float32)
    dy = jnp.asarray(dy, jnp.float32)
    g = jnp.exp(-(dx**2) / (2.0 * config.sigma_x**2) - dy**2 / (2.0 * config.sigma_y**2))
    if config.normalisation == "paper":
        g = g / (2.0 * math.pi * config.sigma_x * config.sigma_y)
    return g


def seq_target(k_tm1: Array, u_tm1: Array, v_tm1: Array, r_t: Array, max_q_t: Array,
               done_t: Array, *, map_shape: tuple[int, int, int], gamma: float,
               config: SEQConfig) -> tuple[Array, Array]:
    """SEQ target maps and loss mask for one push transition (paper eqs. Y_t^u and delta_t^u).

    ``Y = R_t * Filter + gamma * eta * (1 - done_t) * max_a' Q_u(o_t, a')`` on the region behind
    the executed pixel of map ``k_tm1``; ``kappa * Y`` on the corresponding regions of maps
    ``(k_tm1 -+ 1) mod K`` (none if ``kappa`` is 0); every other pixel and bin has mask 0 (no
    loss). Regions and their
    placement are defined in the module docstring. Filter uses offsets relative to the region's
    own anchor pixel, so the anchor gets ``R_t * Filter(0, 0)`` (= R_t for ``"peak1"``). With
    ``config.region == "square"`` (RoManNet's TPG) the region is the square |x| <= k_x,
    |y| <= k_y centred on the anchor and every pixel of it gets the anchor's target.

    Args:
      k_tm1: [] int executed angle bin, in [0, K).
      u_tm1, v_tm1: [] int executed pixel in rotated map k_tm1 (inside the map).
      r_t: [] STP reward.
      max_q_t: [] max over all bins and pixels of the push Q maps of o_t (target network).
      done_t: [] bool, o_t is terminal.
      map_shape: static (K, H, W) of the push Q maps.
      gamma: discount.
      config: SEQ constants.
    Returns:
      target: [K, H, W] float32, gradient stopped (0 outside the mask).
      mask: [K, H, W] float32 in {0, 1}: pixels that carry a loss.
    """
    chex.assert_rank([k_tm1, u_tm1, v_tm1, r_t, max_q_t, done_t], 0)
    chex.assert_type([k_tm1, u_tm1, v_tm1], int)
    num_k, height, width = map_shape
    k = jnp.asarray(k_tm1, jnp.int32)
    bins = jnp.arange(num_k, dtype=jnp.int32)
    next_k = jnp.mod(k + 1, num_k)
    prev_k = jnp.mod(k - 1, num_k)
    is_exec = bins == k
    is_next = (bins == next_k) & ~is_exec
    is_prev = (bins == prev_k) & ~is_exec & ~is_next
    # kappa = 0 leaves the neighbouring bins out (no loss there), rather than pulling them to 0.
    in_set = is_exec | ((is_next | is_prev) if config.kappa > 0 else False)
    angle_weight = jnp.where(is_exec, 1.0, jnp.where(in_set, config.kappa, 0.0))

    # Anchor of each map's region: the executed pixel moved into map j's frame.
    bin_step = jnp.where(is_next, 1, jnp.where(is_prev, -1, 0)).astype(jnp.float32)
    au, av = rotate_pixel(u_tm1, v_tm1, -bin_step * (2.0 * math.pi / num_k), (height, width))
    au, av = round_half_up(au), round_half_up(av)

    rows = jnp.arange(height, dtype=jnp.int32)[None, :, None]
    cols = jnp.arange(width, dtype=jnp.int32)[None, None, :]
    dy = rows - au[:, None, None]
    dx = cols - av[:, None, None]
    square = config.region == "square"  # TPG: centred square, uniform target
    region = ((dx >= -config.k_x) & (dx <= (config.k_x if square else 0))
              & (jnp.abs(dy) <= config.k_y) & in_set[:, None, None])

    bootstrap = bootstrap_weight(r_t, done_t, gamma) * jnp.asarray(max_q_t, jnp.float32)
    spread = jnp.float32(1.0) if square else seq_filter(dx, dy, config)
    y = jnp.asarray(r_t, jnp.float32) * spread + bootstrap
    target = jnp.where(region, angle_weight[:, None, None] * y, 0.0)
    chex.assert_shape(target, map_shape)
    return jax.lax.stop_gradient(target), region.astype(jnp.float32)


def push_loss(q_tm1: Array, target: Array, mask: Array, is_push: Array,
              huber_delta: float = 1.0) -> Array:
    """L_t^u = X(a_t^H) * H(delta_t^u) (paper eqs. delta_t^u, L_t^u), averaged over the mask.

    The Huber loss of ``q_tm1 - target`` is averaged over the masked pixels (so the push loss is
    on the scale of one pixel's loss, whatever the region size) and is 0 for a pick&place
    transition (X = 0).

    Args:
      q_tm1: [K, H, W] push Q maps of o_tm1 (online network).
      target, mask: [K, H, W] from ``seq_target``.
      is_push: [] bool, the high-level action was push.
      huber_delta: Huber threshold.
    Returns:
      [] float32 loss (before importance weighting).
    """
    chex.assert_equal_shape([q_tm1, target, mask])
    chex.assert_rank(is_push, 0)
    per_pixel = huber_loss(q_tm1 - jax.lax.stop_gradient(target), huber_delta) * mask
    loss = jnp.sum(per_pixel) / jnp.maximum(jnp.sum(mask), 1.0)
    return jnp.where(is_push, loss, 0.0)


def push_td_error(q_tm1: Array, target: Array, k_tm1: Array, u_tm1: Array, v_tm1: Array) -> Array:
    """delta_t^u at the executed pixel, Q_u(o_tm1, a_tm1) - Y(a_tm1): [] float32 (for priorities)."""
    chex.assert_equal_shape([q_tm1, target])
    return q_tm1[k_tm1, u_tm1, v_tm1] - jax.lax.stop_gradient(target[k_tm1, u_tm1, v_tm1])
