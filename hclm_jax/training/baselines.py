"""Evaluation-only baselines of the paper's Table II (DESIGN section 9) that train nothing new.

- Pick&Place-only: the clean task's BC pick&place option run alone on the cluttered task
  (``bc_policy.params_policy``; ``python -m experiments.evaluate --task cluttered-X``).
- Pick&Place+Random push: the same option, with "an alternating policy as the high-level
  policy" and "random pushing as the push option" (paper section V-B): ``alternating_policy``.

Choices the paper leaves open (ours, recorded in docs/design-notes.md): the alternation starts
with pick&place at step 0 (even steps pick&place, odd steps push); a random push starts on a
uniformly drawn pixel of the whole image in a uniformly drawn one of the 12 push directions
(``RandomPushConfig.start = "uniform"``, the paper's "random pushing"); ``start = "objects"``
keeps HCLM's random-push rule as a named option (only pixels whose height exceeds
``object_height_threshold``, ``exploration.object_mask``; any pixel if none does); when the
option refuses to act (no valid pick), a random push runs.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.algorithms import exploration
from hclm_jax.algorithms.hrl_config import ExplorationConfig
from hclm_jax.env.env import PICK_PLACE, PUSH, Action

DEFAULT_OBJECT_HEIGHT_THRESHOLD = ExplorationConfig.object_height_threshold  # m, HCLM's rule


PUSH_STARTS = ("uniform", "objects")  # ``RandomPushConfig.start``


@dataclasses.dataclass(frozen=True)
class RandomPushConfig:
    """Random pushes of the Pick&Place+Random push baseline (paper section V-B).

    Attributes:
      start: where a push starts. ``"uniform"`` (default; the paper's "random pushing"): a
        uniformly drawn pixel of the whole heightmap, object or table. ``"objects"`` (ours, a
        named option; HCLM's own random-push rule, ``ExplorationConfig.random_push_on_objects``):
        a uniformly drawn pixel higher than ``object_height_threshold``, any pixel if none is.
      object_height_threshold: metres above the table that count as object for ``"objects"``.
        Ours: ``ExplorationConfig.object_height_threshold`` (0.005), the same rule as HCLM's.
    """

    start: str = "uniform"
    object_height_threshold: float = DEFAULT_OBJECT_HEIGHT_THRESHOLD

    def __post_init__(self):
        check.one_of(self, "start", PUSH_STARTS)
        check.real(self, "object_height_threshold", 0, unit="m")


def random_push(key: jax.Array, height: jax.Array,
                config: RandomPushConfig | None = None) -> Action:
    """A random push of one world.

    Args:
      key: PRNG key.
      height: [H, W] heightmap (m).
      config: where the push starts (``RandomPushConfig``; None: its defaults, a uniform pixel).
    Returns:
      ``Action`` (primitive PUSH, p0 [2] (row, column), p1 zeros, rot of 12 bins, uniform).
    """
    config = RandomPushConfig() if config is None else config
    k_pix, k_rot = jax.random.split(key)
    if config.start == "uniform":
        logits = jnp.zeros(height.size, jnp.float32)
    else:
        mask = exploration.object_mask(height, config.object_height_threshold).reshape(-1)
        logits = jnp.where(jnp.any(mask), jnp.where(mask, 0.0, -jnp.inf), 0.0)
    flat = jax.random.categorical(k_pix, logits)
    w = height.shape[-1]
    p0 = jnp.stack([flat // w, flat % w]).astype(jnp.int32)
    rot = jax.random.randint(k_rot, (), 0, workspace.PUSH_ROTATIONS, jnp.int32)
    return Action(primitive=jnp.int32(PUSH), p0=p0, p1=jnp.zeros(2, jnp.int32), rot=rot)


def alternating_policy(pick_place_policy: Callable, config: RandomPushConfig | None = None, *,
                       push_start: str | None = None) -> Callable:
    """Pick&Place+Random push: ``policy(params, key, state) -> (Action, valid)`` for one world.

    Args:
      pick_place_policy: ``f(params, key, state) -> (Action, valid)``, e.g.
        ``bc_policy.params_policy(config)`` (its ``params`` are passed through).
      config: the random pushes (``RandomPushConfig``; None: its defaults).
      push_start: shorthand for ``config.start`` (``experiments.evaluate``'s ``--policy``
        names), applied over ``config``.
    Returns:
      The policy; it always acts (valid True). Even ``state.steps`` pick&place, odd push.
    """
    config = RandomPushConfig() if config is None else config
    if push_start is not None:
        config = dataclasses.replace(config, start=push_start)

    def policy(params, key, state):
        k_pp, k_push = jax.random.split(key)
        pp, pp_valid = pick_place_policy(params, k_pp, state)
        push = random_push(k_push, state.obs.height, config)
        do_pp = (state.steps % 2 == 0) & jnp.asarray(pp_valid, bool)
        action = jax.tree_util.tree_map(lambda a, b: jnp.where(do_pp, a, b),
                                        Action(primitive=jnp.int32(PICK_PLACE),
                                               p0=jnp.asarray(pp.p0, jnp.int32),
                                               p1=jnp.asarray(pp.p1, jnp.int32),
                                               rot=jnp.asarray(pp.rot, jnp.int32)), push)
        return action, jnp.ones((), bool)

    return policy
