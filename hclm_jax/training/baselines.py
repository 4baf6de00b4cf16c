"""Evaluation-only baselines of the paper's Table II (DESIGN section 9) that train nothing new.

- Pick&Place-only: the clean task's BC pick&place option run alone on the cluttered task
  (``bc_policy.params_policy``; ``python -m experiments.evaluate --task cluttered-X``).
- Pick&Place+Random push: the same option, with "an alternating policy as the high-level
  policy" and "random pushing as the push option" (paper section V-B): ``alternating_policy``.

Choices the paper leaves open (ours, recorded in docs/design-notes.md): the alternation starts
with pick&place at step 0 (even steps pick&place, odd steps push); a random push starts on a
uniformly drawn pixel of the whole image (``push_start="uniform"``, the paper's "random
pushing"; ``"objects"``: only pixels whose height exceeds ``object_height_threshold``, the rule
of HCLM's random pushes, ``exploration.object_mask``, any pixel if none does) in a uniformly
drawn one of the 12 push directions; when the option refuses to act (no valid pick), a random
push runs.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from hclm_jax import workspace
from hclm_jax.algorithms import exploration
from hclm_jax.algorithms.hrl_config import ExplorationConfig
from hclm_jax.env.env import PICK_PLACE, PUSH, Action

DEFAULT_OBJECT_HEIGHT_THRESHOLD = ExplorationConfig.object_height_threshold  # m, HCLM's rule


PUSH_STARTS = ("uniform", "objects")  # ``random_push(start=...)``


def random_push(key: jax.Array, height: jax.Array,
                threshold: float = DEFAULT_OBJECT_HEIGHT_THRESHOLD,
                start: str = "uniform") -> Action:
    """A random push of one world.

    Args:
      key: PRNG key.
      height: [H, W] heightmap (m).
      threshold: pixels higher than this count as objects (``start="objects"`` only).
      start: ``"uniform"`` (any pixel of the image, the paper's) or ``"objects"`` (object
        pixels; any pixel if there are none).
    Returns:
      ``Action`` (primitive PUSH, p0 [2], p1 zeros, rot of 12 bins).
    """
    if start not in PUSH_STARTS:
        raise ValueError(f"start must be one of {PUSH_STARTS}, got {start!r}")
    k_pix, k_rot = jax.random.split(key)
    mask = exploration.object_mask(height, threshold).reshape(-1)
    if start == "uniform":
        mask = jnp.ones_like(mask)
    logits = jnp.where(jnp.any(mask), jnp.where(mask, 0.0, -jnp.inf), 0.0)
    flat = jax.random.categorical(k_pix, logits)
    w = height.shape[-1]
    p0 = jnp.stack([flat // w, flat % w]).astype(jnp.int32)
    rot = jax.random.randint(k_rot, (), 0, workspace.PUSH_ROTATIONS, jnp.int32)
    return Action(primitive=jnp.int32(PUSH), p0=p0, p1=jnp.zeros(2, jnp.int32), rot=rot)


def alternating_policy(pick_place_policy: Callable,
                       threshold: float = DEFAULT_OBJECT_HEIGHT_THRESHOLD,
                       push_start: str = "uniform") -> Callable:
    """Pick&Place+Random push: ``policy(params, key, state) -> (Action, valid)`` for one world.

    Args:
      pick_place_policy: ``f(params, key, state) -> (Action, valid)``, e.g.
        ``bc_policy.params_policy(config)`` (its ``params`` are passed through).
      threshold: object height threshold of the random pushes (m), for ``push_start="objects"``.
      push_start: where random pushes start (``random_push``'s ``start``).
    Returns:
      The policy; it always acts (valid True). Even ``state.steps`` pick&place, odd push.
    """

    def policy(params, key, state):
        k_pp, k_push = jax.random.split(key)
        pp, pp_valid = pick_place_policy(params, k_pp, state)
        push = random_push(k_push, state.obs.height, threshold, push_start)
        do_pp = (state.steps % 2 == 0) & jnp.asarray(pp_valid, bool)
        action = jax.tree_util.tree_map(lambda a, b: jnp.where(do_pp, a, b),
                                        Action(primitive=jnp.int32(PICK_PLACE),
                                               p0=jnp.asarray(pp.p0, jnp.int32),
                                               p1=jnp.asarray(pp.p1, jnp.int32),
                                               rot=jnp.asarray(pp.rot, jnp.int32)), push)
        return action, jnp.ones((), bool)

    return policy
