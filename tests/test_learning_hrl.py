"""Learning test of HCLM's high level (issue 11): in a small scene, DLAN's high-level Q learns to
prefer push where the target is buried and pick&place where it is free, and does not when
learning is switched off (the same run with the gradient zeroed).

The scene is a 32 x 16 heightmap view (the tiny DLAN of tests/test_hrl_update.py) holding a red
4 cm target block at a random place, either free or buried under a taller grey cube. The
transitions are those the STP reward gives there (paper IV-D), drawn as HCLM's training draws
them (high level uniform, epsilon 1):

- free + pick&place: reward 1, terminal (the target is placed);
- free + push: reward 0 (nothing is uncovered); the push option's greedy push, so that TSUS
  lets it update the high level in stage two (the first half of the updates are stage one,
  where only successful pushes do);
- buried + pick&place: reward 0 (the cup lifts the grey cube, no progress);
- buried + push: reward W(push) = 0.75, the next view shows the target free.

After 200 updates on such batches, argmax Q_high on 32 held-out scenes must be pick&place on
free and push on buried scenes (at least 90 % right); the same run with learning switched off
(each update computed, its new parameters dropped) stays at or below 75 %: its Q_high starts
at 0 everywhere and does not depend on the scene.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace
from hclm_jax.algorithms import hrl
from hclm_jax.algorithms.hrl_config import HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH
from hclm_jax.networks import dlan
from hclm_jax.networks.two_stream import TwoStreamConfig
from test_hrl_update import CONFIG, fast_init

TINY = dataclasses.replace(CONFIG.dlan, two_stream=TwoStreamConfig(
    use_clip=False, rgb_width=4, decoder_width=4, depth_width=4), high_width=8, high_hidden=16)
H, W = TINY.image_shape
BATCH = 8
# 200, not 100 (session 12): after 100 updates this machine's fresh install gave 26/32 (the
# code that passed CI in session 11 too); 150 gave 29/32, 200 gave 32/32 and learning-off 16/32.
UPDATES = 200
RED, GREY = np.array([220, 30, 30], np.uint8), np.array([128, 128, 128], np.uint8)


def scenes(rng, buried):
    """Views [N, H, W, 6] (``workspace.network_input``) of a red block (4 x 4 px, 4 cm high) on a
    brown table with colour noise, covered by a 6 x 6 px grey cube 8 cm high where ``buried``."""
    n = len(buried)
    rgb = np.broadcast_to(np.array([120, 90, 60], np.uint8), (n, H, W, 3)).copy()
    rgb = np.clip(rgb + rng.integers(-10, 11, size=rgb.shape), 0, 255).astype(np.uint8)
    height = np.zeros((n, H, W), np.float32)
    for i in range(n):
        r, c = rng.integers(3, H - 7), rng.integers(3, W - 7)
        rgb[i, r:r + 4, c:c + 4] = RED
        height[i, r:r + 4, c:c + 4] = 0.04
        if buried[i]:
            rgb[i, r - 1:r + 5, c - 1:c + 5] = GREY
            height[i, r - 1:r + 5, c - 1:c + 5] = 0.08
    return workspace.network_input(jnp.asarray(rgb), jnp.asarray(height))


def transitions(rng):
    """A batch of ``BATCH`` scene transitions under the uniform high level (module docstring)."""
    buried = rng.random(BATCH) < 0.5
    a_high = np.where(rng.random(BATCH) < 0.5, HIGH_LEVEL_PUSH, HIGH_LEVEL_PICK_PLACE)
    push = a_high == HIGH_LEVEL_PUSH
    r = np.where(buried, np.where(push, 0.75, 0.0), np.where(push, 0.0, 1.0)).astype(np.float32)
    done = ~buried & ~push
    seed = int(rng.integers(1 << 30))
    obs_tm1 = scenes(np.random.default_rng(seed), buried)
    # The next view: the same scene with the target uncovered after a successful push, else
    # unchanged (a placed target ends the episode; its next view is not bootstrapped).
    obs_t = scenes(np.random.default_rng(seed), buried & ~push)
    u, v, _ = dlan.image_to_map_pixel(H // 2, W // 2, 0, TINY)
    full = lambda x, dt: jnp.full((BATCH,), x, dt)  # noqa: E731
    return hrl.HRLBatch(obs_tm1=obs_tm1, a_high=jnp.asarray(a_high, jnp.int32),
                        push_k=full(0, jnp.int32), push_u=full(u, jnp.int32),
                        push_v=full(v, jnp.int32), is_random_push=full(False, bool),
                        r_t=jnp.asarray(r), done_t=jnp.asarray(done), obs_t=obs_t,
                        weights=full(1.0, jnp.float32))


def initial_variables(obs):
    """``fast_init`` with the high level's last layer zeroed: Q_high starts at 0 everywhere."""
    def zero_last(path, x):
        name = jax.tree_util.keystr(path)
        return jnp.zeros_like(x) if "'high_level'" in name and "'fc2'" in name else x

    return jax.tree_util.tree_map_with_path(zero_last, fast_init(dlan.DLAN(TINY), obs))


def train_high_level(learning: bool) -> float:
    """Share of 32 held-out scenes where argmax Q_high is the right primitive after training
    (``learning`` False: the same updates are computed and their new parameters dropped)."""
    config = dataclasses.replace(CONFIG, dlan=TINY, hrl=dataclasses.replace(
        CONFIG.hrl, target_update_period=10))
    obs0 = scenes(np.random.default_rng(0), np.zeros(1, bool))
    state = hrl.init_train_state(jax.random.key(0), config, obs0, variables=initial_variables(obs0))
    rng = np.random.default_rng(1)
    update = jax.jit(lambda s, b, epoch: hrl.update_step(s, b, epoch, config)[:2])
    step = update if learning else (lambda s, b, epoch: (s, update(s, b, epoch)[1]))
    for i in range(UPDATES):  # TSUS stage one (epoch 0), then stage two (epoch tau)
        epoch = jnp.int32(0 if i < UPDATES // 2 else config.hrl.tau)
        state, metrics = step(state, transitions(rng), epoch)
        assert all(np.isfinite(float(m)) for m in metrics.values())
    test_rng = np.random.default_rng(2)
    buried = np.arange(32) % 2 == 1
    q_high = dlan.DLAN(TINY).apply(state.variables, scenes(test_rng, buried), method="q_high_only")
    choice = np.asarray(jnp.argmax(q_high, axis=-1))
    want = np.where(buried, HIGH_LEVEL_PUSH, HIGH_LEVEL_PICK_PLACE)
    return float(np.mean(choice == want))


@pytest.mark.parametrize("learning", [True, False], ids=["learning-on", "learning-off"])
def test_high_level_prefers_push_when_buried_and_pick_place_when_free(learning):
    accuracy = train_high_level(learning)
    if learning:
        assert accuracy >= 0.9, accuracy
    else:  # the test above can fail: without learning the same check is not met
        assert accuracy <= 0.75, accuracy
