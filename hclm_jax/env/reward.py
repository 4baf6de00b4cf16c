"""The Stepwise Task Progression (STP) reward (paper section IV-D), owned by the environment.

``Env.step`` computes it from the task progress before and after an action; the learner reads
it from the transition.
"""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

Array = jax.Array


def stp_reward(progress_tm1: Array, progress_t: Array, is_push: Array, success: Array,
               push_weight: float = 0.75, pick_place_weight: float = 1.0) -> Array:
    """Stepwise Task Progression reward R_t (paper section IV-D, eq. R_t).

    ``R = d`` if ``d = progress_t - progress_tm1 < 0``, else ``W(a) * success`` with
    W = ``push_weight`` (paper 0.75) for a push and ``pick_place_weight`` (paper 1) for a
    pick&place. Success of a push: it lowered at least one object; of a pick&place: it
    completed the next subtask (decided by the environment).

    Args:
      progress_tm1: [] task progress before the action, in [0, 1].
      progress_t: [] task progress after it.
      is_push: [] bool, the high-level action was push.
      success: [] bool, the action succeeded.
    Returns:
      [] float32 reward.
    """
    chex.assert_rank([progress_tm1, progress_t, is_push, success], 0)
    delta = jnp.asarray(progress_t, jnp.float32) - jnp.asarray(progress_tm1, jnp.float32)
    weight = jnp.where(is_push, push_weight, pick_place_weight).astype(jnp.float32)
    return jnp.where(delta < 0, delta, weight * jnp.asarray(success, jnp.float32))
