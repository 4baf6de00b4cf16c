"""Epsilon schedules and epsilon-greedy choices of the high level and the push option."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax.algorithms import exploration as ex
from hclm_jax.algorithms.hrl_config import ExplorationConfig

# One compiled program each, shared by the tests (compiles dominate their time on CPU).
_push = jax.jit(jax.vmap(ex.select_push, in_axes=(0, None, None, None)))
_high_level = jax.jit(jax.vmap(ex.select_high_level, in_axes=(0, None, None)))


def test_push_epsilon_schedule_endpoints():
    c = ExplorationConfig(push_epsilon_decay_epochs=10.0)
    eps = ex.push_epsilon(jnp.array([0.0, 5.0, 10.0, 15.0, -1.0]), c)
    np.testing.assert_allclose(eps, [0.5, 0.3, 0.1, 0.1, 0.5], rtol=1e-6)
    assert float(ex.push_epsilon(jnp.float32(3.0), c, training=False)) == 0.0
    no_decay = ExplorationConfig(push_epsilon_decay_epochs=0.0)
    assert float(ex.push_epsilon(jnp.float32(0.0), no_decay)) == pytest.approx(0.1)
    assert ex.high_level_epsilon(c) == 1.0
    assert ex.high_level_epsilon(c, training=False) == 0.0
    with pytest.raises(ValueError, match="push_epsilon_start"):
        ExplorationConfig(push_epsilon_start=1.5)


def test_greedy_choices_equal_argmax():
    q = jax.random.normal(jax.random.key(0), (12, 7, 5))
    keys = jax.random.split(jax.random.key(1), 16)
    picks = _push(keys, q, jnp.float32(0.0), None)
    expected = np.unravel_index(int(jnp.argmax(q)), q.shape)
    for name, value in zip("kuv", expected):
        np.testing.assert_array_equal(getattr(picks, name), value)
    assert not bool(picks.is_random.any())
    assert picks.k.dtype == jnp.int32
    q_h = jnp.array([0.2, 0.7])
    hl = _high_level(keys, q_h, jnp.float32(0.0))
    np.testing.assert_array_equal(hl.action, 1)
    assert not bool(hl.is_random.any())


def test_random_choices_are_marked_uniform_and_respect_mask():
    keys = jax.random.split(jax.random.key(2), 2000)
    q = jnp.zeros((4, 3, 3)).at[0, 0, 0].set(10.0)
    valid = jnp.zeros((3, 3), bool).at[1, 2].set(True).at[2, 0].set(True)  # same for every bin
    picks = _push(keys, q, jnp.float32(1.0), jnp.broadcast_to(valid, q.shape))
    assert bool(picks.is_random.all())
    assert bool(jnp.all(valid[picks.u, picks.v]))
    counts = np.bincount(np.asarray(picks.k), minlength=4)
    assert counts.min() > 400  # about 500 per bin
    # An empty mask falls back to all pixels; epsilon 0.5 explores about half of the time.
    none = jnp.zeros((4, 3, 3), bool)
    picks = _push(keys, q, jnp.float32(0.5), none)
    frac = float(picks.is_random.mean())
    assert 0.45 < frac < 0.55
    greedy = ~picks.is_random
    assert bool(jnp.all(jnp.where(greedy, (picks.k == 0) & (picks.u == 0) & (picks.v == 0), True)))
    hl = _high_level(keys, jnp.array([5.0, 0.0]), jnp.float32(1.0))
    assert bool(hl.is_random.all())
    assert 0.45 < float(hl.action.mean()) < 0.55


def test_random_push_mask_follows_config():
    height = jnp.array([[0.0, 0.004], [0.006, 0.04]])
    np.testing.assert_array_equal(ex.random_push_mask(height, ExplorationConfig()),
                                  [[False, False], [True, True]])
    assert ex.random_push_mask(height, ExplorationConfig(random_push_on_objects=False)) is None
