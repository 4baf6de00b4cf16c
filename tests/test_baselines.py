"""Evaluation-only baselines (paper Table II): random pushes and the alternating high level."""
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace
from hclm_jax.env.env import PICK_PLACE, PUSH, Action
from hclm_jax.training import baselines

OBJECTS = baselines.RandomPushConfig(start="objects")


def _state(steps, height):
    return types.SimpleNamespace(steps=jnp.int32(steps), obs=types.SimpleNamespace(height=height))


def test_random_push_starts_on_objects():
    height = jnp.zeros((32, 16)).at[10:12, 3:5].set(0.04)
    for i in range(20):
        a = baselines.random_push(jax.random.key(i), height, OBJECTS)
        r, c = np.asarray(a.p0)
        assert int(a.primitive) == PUSH and 10 <= r < 12 and 3 <= c < 5
        assert 0 <= int(a.rot) < workspace.PUSH_ROTATIONS
    # No object: any pixel of the image.
    a = baselines.random_push(jax.random.key(0), jnp.zeros((32, 16)), OBJECTS)
    assert 0 <= int(a.p0[0]) < 32 and 0 <= int(a.p0[1]) < 16


def test_random_push_is_uniform_over_the_image_by_default():
    """The paper's "random pushing": start pixels cover the image, objects or not."""
    height = jnp.zeros((32, 16)).at[10:12, 3:5].set(0.04)
    p0 = np.stack([np.asarray(baselines.random_push(jax.random.key(i), height).p0)
                   for i in range(200)])
    on_object = (p0[:, 0] >= 10) & (p0[:, 0] < 12) & (p0[:, 1] >= 3) & (p0[:, 1] < 5)
    assert on_object.mean() < 0.1  # 4 of 512 pixels
    assert len({tuple(p) for p in p0}) > 150
    assert p0[:, 0].min() < 4 and p0[:, 0].max() > 27 and p0[:, 1].min() < 2 and p0[:, 1].max() > 13


def test_random_push_config_checks_its_fields():
    assert baselines.RandomPushConfig().start == "uniform"  # the paper's default
    with pytest.raises(ValueError, match="RandomPushConfig.start must be one of"):
        baselines.RandomPushConfig(start="edges")
    with pytest.raises(ValueError, match="RandomPushConfig.object_height_threshold"):
        baselines.RandomPushConfig(object_height_threshold=-0.01)
    with pytest.raises(ValueError, match="RandomPushConfig.start must be one of"):
        baselines.alternating_policy(lambda p, k, s: None, push_start="edges")


def test_alternating_policy_picks_on_even_steps_and_pushes_otherwise():
    height = jnp.zeros((32, 16)).at[20, 7].set(0.05)
    pp_action = Action(primitive=jnp.int32(PICK_PLACE), p0=jnp.array([1, 2]), p1=jnp.array([3, 4]),
                       rot=jnp.int32(17))

    def option(valid):
        return lambda params, key, state: (pp_action, jnp.asarray(valid))

    pol = baselines.alternating_policy(option(True), OBJECTS)
    a0, v0 = pol(None, jax.random.key(0), _state(0, height))
    assert bool(v0) and int(a0.primitive) == PICK_PLACE and int(a0.rot) == 17
    np.testing.assert_array_equal(a0.p1, [3, 4])
    a1, v1 = pol(None, jax.random.key(0), _state(1, height))
    assert bool(v1) and int(a1.primitive) == PUSH
    np.testing.assert_array_equal(a1.p0, [20, 7])  # the only object pixel
    # The named shorthand of experiments.evaluate's --policy pp-object-push: the same pushes.
    a1s, _ = baselines.alternating_policy(option(True), push_start="objects")(
        None, jax.random.key(0), _state(1, height))
    np.testing.assert_array_equal(a1s.p0, [20, 7])
    # The option refuses (no visible target): a random push instead.
    a2, _ = baselines.alternating_policy(option(False))(None, jax.random.key(0),
                                                         _state(2, height))
    assert int(a2.primitive) == PUSH
