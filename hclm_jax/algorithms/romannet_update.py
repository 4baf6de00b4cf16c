"""RoManNet's Q-learning update: replay batch, train state, loss and the jitted step (issue 13).

The three GR-ConvNets of ``romannet`` each learn only from their own primitive's transitions:
push y = r_push + gamma eta V'(o_t); pick y = r_pick + gamma eta Q'_place(o_tm1, executed place);
place y = r_place + gamma eta V'(o_t), with V' the global max of the target maps and eta the
paper's reward gate (``q_targets.bootstrap_weight``); each loss is ``romannet.label_loss`` (TPG's
Gaussian label around the executed pixel). Split from ``romannet`` (networks, TPG, LAE and
action selection) so that each module stays under 500 lines.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from hclm_jax.algorithms import q_targets
from hclm_jax.algorithms.romannet import (LAEState, QMaps, RoManNetConfig, init_variables,
                                          label_loss, lae_init, q_for_bins, q_maps)

Array = jax.Array


class Batch(NamedTuple):
    """A replay sample of B transitions (map coordinates, at ``config.image_shape``).

    obs_tm1, obs_t: [B, H, W, 4] RGB-D; is_push: [B] bool; push_k/u/v, pick_u/v, place_k/u/v:
    [B] int32 (the executed action; the unused primitive's fields are ignored); r_push, r_pick,
    r_place: [B] float32 TPG rewards; done_t: [B] bool terminal; weights: [B] importance
    weights."""

    obs_tm1: Array
    is_push: Array
    push_k: Array
    push_u: Array
    push_v: Array
    pick_u: Array
    pick_v: Array
    place_k: Array
    place_u: Array
    place_v: Array
    r_push: Array
    r_pick: Array
    r_place: Array
    done_t: Array
    obs_t: Array
    weights: Array


@flax.struct.dataclass
class TrainState:
    """Online and target variables of the three nets, SGD state, update count, LAE state."""

    params: dict
    target_params: dict
    opt_state: optax.OptState
    step: Array
    lae: LAEState


def make_optimizer(config: RoManNetConfig) -> optax.GradientTransformation:
    """The release's SGD: L2 weight decay, then momentum SGD."""
    return optax.chain(optax.add_decayed_weights(config.weight_decay),
                       optax.sgd(config.learning_rate, momentum=config.momentum))


def init_train_state(key: Array, config: RoManNetConfig, variables: dict | None = None
                     ) -> TrainState:
    """Fresh nets (or ``variables``), a target copy in buffers of its own (the runtime donates
    the state to the update), SGD state, step 0 and LAE's initial state."""
    params = init_variables(config, key) if variables is None else variables
    return TrainState(params=params, target_params=jax.tree_util.tree_map(jnp.copy, params),
                      opt_state=make_optimizer(config).init(params), step=jnp.int32(0),
                      lae=lae_init(config))


def values(maps: QMaps) -> Array:
    """[B] the global max of the three maps (the greedy value V)."""
    return jnp.maximum(jnp.max(maps.push, axis=(1, 2, 3)),
                       jnp.maximum(jnp.max(maps.pick, axis=(1, 2, 3)),
                                   jnp.max(maps.place, axis=(1, 2, 3))))


def loss_fn(params: dict, target_params: dict, batch: Batch, config: RoManNetConfig):
    """Mean over the batch of w_i (X_push L_push + X_pp (L_pick + L_place)) (module docstring).

    Online passes compute only the executed bin of each net; the target nets give V'(o_t) (all
    bins) and Q'_place(o_tm1) at the executed place bin. Returns (loss, aux) with aux: per-
    transition ``loss`` [B], ``td`` [B] (|TD| of the executed pixels, summed for pick&place:
    the new priorities) and ``v_t`` [B] (V'(o_t))."""
    b = batch.obs_tm1.shape[0]
    tgt = q_maps(target_params, batch.obs_t, config)
    v_t = jax.lax.stop_gradient(values(tgt))
    q_place_tgt = q_for_bins(target_params["place"], batch.obs_tm1, batch.place_k[:, None],
                             config.place_rotations, config)[:, 0]
    q_place_tgt = jax.lax.stop_gradient(q_place_tgt[jnp.arange(b), batch.place_u, batch.place_v])
    q_push = q_for_bins(params["push"], batch.obs_tm1, batch.push_k[:, None],
                        config.push_rotations, config)[:, 0]
    q_pick = q_for_bins(params["pick"], batch.obs_tm1, jnp.zeros((b, 1), jnp.int32), 1,
                        config)[:, 0]
    q_place = q_for_bins(params["place"], batch.obs_tm1, batch.place_k[:, None],
                         config.place_rotations, config)[:, 0]
    gamma = config.gamma
    bw = jax.vmap(q_targets.bootstrap_weight, in_axes=(0, 0, None))
    y_push = batch.r_push + bw(batch.r_push, batch.done_t, gamma) * v_t
    y_place = batch.r_place + bw(batch.r_place, batch.done_t, gamma) * v_t
    y_pick = batch.r_pick + bw(batch.r_pick, jnp.zeros_like(batch.done_t), gamma) * q_place_tgt
    one = jax.vmap(functools.partial(label_loss, config=config))
    l_push, td_push = one(q_push, y_push, batch.push_u, batch.push_v)
    l_pick, td_pick = one(q_pick, y_pick, batch.pick_u, batch.pick_v)
    l_place, td_place = one(q_place, y_place, batch.place_u, batch.place_v)
    per = jnp.where(batch.is_push, l_push, l_pick + l_place)
    td = jnp.where(batch.is_push, jnp.abs(td_push), jnp.abs(td_pick) + jnp.abs(td_place))
    loss = jnp.mean(batch.weights * per)
    return loss, {"loss": per, "td": td, "v_t": v_t}


@functools.partial(jax.jit, static_argnames=("config",))
def update_step(state: TrainState, batch: Batch, config: RoManNetConfig):
    """One SGD step, the hard target copy every ``target_update_period`` updates.

    Returns (state, metrics (flat ``train/...`` scalars), priorities [B] = |TD| >= 0). The LAE
    state is not touched here: the loop feeds ``metrics["train/loss"]`` to ``lae_update``."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, state.target_params, batch, config)
    opt = make_optimizer(config)
    updates, opt_state = opt.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    step = state.step + 1
    target = optax.periodic_update(params, state.target_params, step,
                                   config.target_update_period)
    metrics = {"train/loss": loss, "train/grad_norm": optax.tree.norm(grads),
               "train/abs_td": jnp.mean(aux["td"]), "train/v_t_mean": jnp.mean(aux["v_t"]),
               "train/push_fraction": jnp.mean(batch.is_push.astype(jnp.float32))}
    new = state.replace(params=params, target_params=target, opt_state=opt_state, step=step)
    return new, metrics, jnp.nan_to_num(aux["td"], nan=0.0, posinf=0.0)
