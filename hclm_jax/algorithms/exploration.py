"""Epsilon-greedy exploration of HCLM's high level and push option (paper section IV-F).

Paper: high-level epsilon 1 during training, push epsilon 0.5 annealed to 0.1. Ours: the push
epsilon falls linearly over ``ExplorationConfig.push_epsilon_decay_epochs`` epochs (fractional
epochs, so the loop may pass ``epoch + step / steps_per_epoch``), evaluation is greedy (both
epsilons 0 by default), and random pushes may be restricted to object pixels. Every choice
reports whether exploration made it: ``is_random`` of a push is TSUS's 1 - Psi(a).

All functions are pure and work on one decision; ``vmap`` them over envs (with split keys).
"""
from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from hclm_jax.algorithms.hrl_config import ExplorationConfig

Array = jax.Array


class PushChoice(NamedTuple):
    """A push in push-map coordinates: bin k, pixel (u, v) of rotated map k (see ``q_targets``).

    Attributes:
      k, u, v: [] int32.
      is_random: [] bool, chosen by exploration rather than argmax.
    """

    k: Array
    u: Array
    v: Array
    is_random: Array


class HighLevelChoice(NamedTuple):
    """A high-level action (``HIGH_LEVEL_PUSH`` or ``HIGH_LEVEL_PICK_PLACE``).

    Attributes:
      action: [] int32.
      is_random: [] bool, chosen by exploration (even when it equals the greedy action).
    """

    action: Array
    is_random: Array


def linear_schedule(count: Array, start: float, end: float, transition: float) -> Array:
    """``start + (end - start) * clip(count / transition, 0, 1)``, float32 of count's shape.

    ``end`` at once when ``transition`` is 0.
    """
    count = jnp.asarray(count, jnp.float32)
    if transition <= 0:
        return jnp.full(count.shape, end, jnp.float32)
    frac = jnp.clip(count / transition, 0.0, 1.0)
    return (start + (end - start) * frac).astype(jnp.float32)


def push_epsilon(epoch: Array, config: ExplorationConfig, training: bool = True) -> Array:
    """Push-option epsilon at (fractional, 0-based) ``epoch``: 0.5 -> 0.1 (paper values) in training.

    Returns ``config.push_epsilon_eval`` when not ``training``.
    """
    if not training:
        return jnp.full(jnp.shape(epoch), config.push_epsilon_eval, jnp.float32)
    return linear_schedule(epoch, config.push_epsilon_start, config.push_epsilon_end,
                           config.push_epsilon_decay_epochs)


def high_level_epsilon(config: ExplorationConfig, training: bool = True) -> float:
    """High-level epsilon: ``high_level_epsilon_train`` (paper 1.0) or ``..._eval`` (ours 0.0)."""
    return config.high_level_epsilon_train if training else config.high_level_epsilon_eval


def object_mask(height: Array, threshold: float) -> Array:
    """Pixels where the heightmap exceeds ``threshold`` metres: bool of ``height``'s shape.

    For random pushes, pass the heightmaps in push-map frames ([K, H, W], rotated as DLAN rotates
    its input), so the mask and the Q maps index the same pixels.
    """
    return jnp.asarray(height) > threshold


def random_push_mask(height: Array, config: ExplorationConfig) -> Array | None:
    """``valid`` for ``select_push``: ``object_mask`` if ``random_push_on_objects``, else None."""
    if not config.random_push_on_objects:
        return None
    return object_mask(height, config.object_height_threshold)


def _is_explore(key: Array, epsilon: Array) -> Array:
    return jax.random.uniform(key, (), jnp.float32) < epsilon


def push_explores(key: Array, epsilon: Array) -> Array:
    """[] bool: whether ``select_push(key, ..., epsilon)`` explores (its ``is_random``), drawn
    from the same key before any Q map exists, so that a caller computes push maps only for
    the greedy pushes (``hrl.act_push``)."""
    return _is_explore(jax.random.split(key)[0], epsilon)


def select_push(key: Array, q_push: Array, epsilon: Array, valid: Array | None = None) -> PushChoice:
    """Epsilon-greedy push over all bins and pixels.

    With probability ``epsilon`` a uniformly random (bin, pixel) among ``valid`` ones (all of them
    when ``valid`` is None or has none), else ``argmax q_push`` (first index on ties; paper eq.
    a^u = argmax Q_u).

    Args:
      key: PRNG key.
      q_push: [K, H, W] push Q maps (rotated frames).
      epsilon: [] exploration probability.
      valid: optional bool [K, H, W] or [H, W] (broadcast over bins): where random pushes may start.
    Returns:
      PushChoice.
    """
    chex.assert_rank(q_push, 3)
    chex.assert_rank(epsilon, 0)
    _, key_pixel = jax.random.split(key)
    shape = q_push.shape
    greedy = jnp.argmax(q_push.reshape(-1))
    if valid is None:
        allowed = jnp.ones(shape, bool)
    else:
        allowed = jnp.broadcast_to(jnp.asarray(valid, bool), shape)
        allowed = jnp.where(jnp.any(allowed), allowed, True)
    logits = jnp.where(allowed.reshape(-1), 0.0, -jnp.inf)
    random = jax.random.categorical(key_pixel, logits)
    is_random = push_explores(key, epsilon)
    k, u, v = jnp.unravel_index(jnp.where(is_random, random, greedy), shape)
    return PushChoice(k=k.astype(jnp.int32), u=u.astype(jnp.int32), v=v.astype(jnp.int32),
                      is_random=is_random)


def select_high_level(key: Array, q_h: Array, epsilon: Array) -> HighLevelChoice:
    """Epsilon-greedy high-level action (paper eq. a^H = argmax Q_H; epsilon 1 in training).

    Args:
      key: PRNG key.
      q_h: [A] high-level Q values, A = 2 (push, pick&place).
      epsilon: [] exploration probability.
    Returns:
      HighLevelChoice.
    """
    chex.assert_rank([q_h, epsilon], [1, 0])
    key_explore, key_action = jax.random.split(key)
    random = jax.random.randint(key_action, (), 0, q_h.shape[0], jnp.int32)
    is_random = _is_explore(key_explore, epsilon)
    action = jnp.where(is_random, random, jnp.argmax(q_h).astype(jnp.int32))
    return HighLevelChoice(action=action, is_random=is_random)
