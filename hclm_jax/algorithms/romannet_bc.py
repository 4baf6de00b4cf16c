"""RoManNet-demo's pick and place networks trained by behaviour cloning (paper V-B; issue 13 item 2).

"RoManNet-demo uses BC to train the pick and place network on the same dataset as the
two-stream Transporter" (HCLM paper, section V-B): the pick and place nets are RoManNet's own
GR-ConvNets (``romannet.q_for_bins``: rotate the padded input, GR-ConvNet, rotate the map back),
trained on the demos' (pick pixel, place pixel, place bin) with HCLM's BC loss (paper IV-F: a
one-hot label over pixels x rotations, softmax cross-entropy, ``bc.action_loss``; the paper
does not name RoManNet-demo's BC loss, ours), 1 pick rotation and the env's 36 place bins (as
the two-stream Transporter). Adam (``BCConfig``'s default learning rate 1e-4, HCLM's BC).

Pure functions over ``variables = {"pick": ..., "place": ...}``. The BC run over the demo
datasets (``python -m experiments.train --method romannet-bc``) is
``hclm_jax.training.romannet_bc_train``; the trained nets as HRL's pick&place option are
``hclm_jax.training.romannet_option``.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.algorithms import romannet as rm
from hclm_jax.networks.grconvnet import GRConvNet

Array = jax.Array
BC_NETS = ("pick", "place")


def init_variables(config: rm.RoManNetConfig, key: Array) -> dict:
    """``{"pick", "place"}``: two independently initialised GR-ConvNets."""
    s = rm.padded_side(config.image_shape)
    x = jnp.zeros((1, s, s, config.network.in_channels), jnp.float32)
    k_pick, k_place = jax.random.split(key)
    net = GRConvNet(config.network)
    return {"pick": net.init(k_pick, x), "place": net.init(k_place, x)}


def logits(variables: dict, x: Array, config: rm.RoManNetConfig) -> tuple[Array, Array]:
    """Pick logits [B, 1, H, W] and place logits [B, K_place, H, W] of RGB-D ``x`` [B, H, W, 4]."""
    b = x.shape[0]
    pick = rm.q_for_bins(variables["pick"], x, rm.all_bins(b, 1), 1, config)
    k = config.place_rotations
    place = rm.q_for_bins(variables["place"], x, rm.all_bins(b, k), k, config)
    return pick, place


class Batch(NamedTuple):
    """Demo samples: obs [B, H, W, 4] RGB-D; pick [B, 2], place [B, 2] pixels (row, col) of the
    nets' image; place_bin [B] int32 of ``place_rotations``."""

    obs: Array
    pick: Array
    place: Array
    place_bin: Array


def loss_fn(params: dict, batch: Batch, config: rm.RoManNetConfig) -> tuple[Array, dict]:
    """Mean over the batch of CE(pick logits, one-hot pick) + CE(place logits, one-hot place
    (pixel, bin)) (paper IV-F's BC loss on each map).

    Returns (loss [], {"loss_pick", "loss_place", "acc_pick", "acc_place"}: batch means; acc =
    the fraction whose argmax is the label, as ``bc_update.update_step`` reports)."""
    chex.assert_rank([batch.obs, batch.pick, batch.place, batch.place_bin], [4, 2, 2, 1])
    pick, place = logits(params, batch.obs, config)
    l_pick = jax.vmap(bc.action_loss, in_axes=(0, 0, None))(pick, batch.pick, 0)
    l_place = jax.vmap(bc.action_loss)(place, batch.place, batch.place_bin)
    px_pick, _ = jax.vmap(bc.argmax_action)(pick)
    px_place, k_place = jax.vmap(bc.argmax_action)(place)
    acc_pick = jnp.mean(jnp.all(px_pick == batch.pick, axis=-1))
    acc_place = jnp.mean(jnp.all(px_place == batch.place, axis=-1) & (k_place == batch.place_bin))
    return jnp.mean(l_pick + l_place), {"loss_pick": jnp.mean(l_pick),
                                        "loss_place": jnp.mean(l_place),
                                        "acc_pick": acc_pick, "acc_place": acc_place}


@flax.struct.dataclass
class BCState:
    params: dict
    opt_state: optax.OptState
    step: Array


def init_state(params: dict, learning_rate: float) -> BCState:
    return BCState(params=params, opt_state=optax.adam(learning_rate).init(params),
                   step=jnp.int32(0))


@functools.partial(jax.jit, static_argnames=("config", "learning_rate"))
def update_step(state: BCState, batch: Batch, config: rm.RoManNetConfig,
                learning_rate: float) -> tuple[BCState, dict]:
    """One Adam step on ``loss_fn``; returns (state, {"loss", "loss_pick", "loss_place",
    "acc_pick", "acc_place"} before the step; the BC loop writes them as ``train/...``)."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch, config)
    updates, opt_state = optax.adam(learning_rate).update(grads, state.opt_state, state.params)
    new = state.replace(params=optax.apply_updates(state.params, updates), opt_state=opt_state,
                        step=state.step + 1)
    return new, {"loss": loss, **aux}


def greedy_pick_place(variables: dict, x: Array, config: rm.RoManNetConfig
                      ) -> tuple[Array, Array, Array]:
    """Greedy pick&place of one world's RGB-D view ``x`` [H, W, 4]: (pick pixel [2], place
    pixel [2], env place bin []), each the argmax of its map."""
    pick, place = logits(variables, x[None], config)
    p0, _ = bc.argmax_action(pick[0])
    p1, k = bc.argmax_action(place[0])
    return p0, p1, (k * (workspace.PLACE_ROTATIONS // config.place_rotations)).astype(jnp.int32)
