"""A tiny Transporter and its BC settings, shared by the BC tests and their subprocess scripts.

``three_updates`` is imported by the scripts of ``tests/test_sharding.py`` and
``tests/test_multihost.py`` (they put this folder on ``sys.path``), so the one- and
several-device runs there run the same three updates.
"""
from __future__ import annotations

import numpy as np

from hclm_jax.algorithms import bc
from hclm_jax.networks.resnet import ResNet43Config
from hclm_jax.networks.transporter import TransporterConfig


def transporter(place_rotations: int = 2, side: int = 32) -> TransporterConfig:
    """A width-4 Transporter on ``side x side`` images (crop 8, pad 4)."""
    return TransporterConfig(resnet=ResNet43Config(width=4), image_shape=(side, side),
                             place_rotations=place_rotations, crop_size=8, pad=4)


def train_config(net: TransporterConfig, **kw):
    """``bc_train.TrainConfig`` of a Transporter run on 2 demos without augmentation, validated
    and tested on 2 episodes; ``kw`` sets the rest (steps, batch, logging, seeds)."""
    from hclm_jax.training import bc_train

    base = dict(task="block-insertion", method="transporter", network=net, n_demos=2,
                bc=bc.BCConfig(augment=False), eval_episodes=2, test_episodes=2,
                rollout_batch_size=2)
    base.update(kw)
    return bc_train.TrainConfig(**base)


def three_updates(sharding):
    """Three BC updates of ``transporter()`` from key 0 on a fixed batch of 2 samples split over
    the world mesh (gradients summed across it).

    Returns:
      ``(losses, state, nets)``: ``[[loss_pick, loss_place]] * 3``, the final train state and
      the networks (``bc_update.make_networks``).
    """
    import jax

    from hclm_jax.training import bc_update

    nets = bc_update.make_networks(transporter(), 1e-3)
    rng = np.random.default_rng(0)
    batch = {"rgb": rng.integers(0, 255, (2, 32, 32, 3)).astype(np.uint8),
             "height": rng.uniform(0, 0.05, (2, 32, 32)).astype(np.float16),
             "p0": np.array([[8, 9], [20, 21]]), "p1": np.array([[16, 12], [10, 25]]),
             "rot": np.array([0, 1])}
    state = sharding.replicate(bc_update.init_train_state(nets, jax.random.key(0)))
    step = jax.jit(lambda s, b, k: bc_update.update_step(nets, bc.BCConfig(augment=False), s, b, k))
    losses = []
    for i in range(3):
        state, m = step(state, sharding.shard_worlds(batch), jax.random.key(i))
        losses.append([float(m["loss_pick"]), float(m["loss_place"])])
    return losses, state, nets
