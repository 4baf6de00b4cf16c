"""HCLM's hierarchical RL update of DLAN as pure functions (paper sections IV-E, IV-F; DESIGN 8).

Module-level, pure and jittable (brax / purejaxrl style; bind the config with
``functools.partial`` or pass it as the static ``config`` argument):

- ``init_train_state(key, config, example_obs)``: ``HRLTrainState`` (online and target DLAN
  params, frozen CLIP batch statistics, Adam state with the CLIP trunk frozen, step).
- ``hrl_loss(params, target_params, batch_stats, batch, epoch, config)``: loss, aux. Its online
  pass (``online_outputs``) computes, by default (``HRLConfig.online_rotations="touched"``), only
  the 3 push rotations the SEQ loss can touch (``touched_bins``) and the high-level head; the
  target pass runs all K rotations of o_t without gradient. With
  ``HRLConfig.push_maps="push-transitions"`` (fewer FLOPs, slower on a GPU; ``_network_outputs``)
  only push transitions get push maps, online and target; a pick&place transition runs the
  high-level head alone. ``push_maps="needed"`` (``needed_outputs``) stays batched and computes
  online maps for push transitions and target maps for bootstrapping ones, in chunks
  (``run_needed``).
- ``update_step(state, batch, epoch, config)``: one gradient step, the hard target update and
  new replay priorities (jitted, ``config`` static).
- ``act(variables, key, obs, epsilon_high, epsilon_push, config)``: batched epsilon-greedy
  high-level action and push.
- ``act_high`` and ``act_push``: the same decision in two halves with the same random draws,
  push maps only for the observations that need them (``map_needed``; the acting of
  ``HRLConfig.act_chunk > 0``, ``hrl_runtime.policy_step``).

Loss of one transition i (o_tm1, a^H, push (k, u, v), Psi, r_t, done_t, o_t), weighted by its
PER importance weight w_i and averaged over the batch B:

    L = (1 / B) sum_i w_i [ X(a_i) L_u,i + P(a_i, r_i, n) H(delta_H,i) ]

- L_u (``q_targets.push_loss``): Huber loss of Q_u(o_tm1) against the SEQ target
  (``q_targets.seq_target``) over the SEQ region, averaged over its pixels; X(a) = 1 only for
  push transitions, so pick&place transitions give the push branch no gradient. The bootstrap
  max_a' Q_u(o_t, a') is the max of the TARGET network's push maps of o_t over valid map pixels
  (``dlan.valid_push_mask``: pixels that show the image, not padding); the SEQ mask is also
  restricted to valid pixels (padding pixels are never executed, so they carry no loss).
- H(delta_H) (``q_targets.high_level_loss``): Huber loss of Q_H(o_tm1, a^H) against
  y^H = r + gamma eta (1 - done) max_a' Q_H(o_t, a') (target network), gated by TSUS
  (``q_targets.tsus_gate``: before epoch tau only successful pushes update the high level;
  afterwards all greedy pushes and the successful random ones; pick&place always). The gate is
  0 for every transition when ``hrl.high_level`` is not "learned" (the ablations without the
  learned high level), so only the push branch trains.
- Priorities (returned, for ``replay.update_priorities``, which adds its ``priority_eps``):
  ``X(a) |delta_u| + P |delta_H|`` with delta_u the push TD error at the executed pixel
  (``q_targets.push_td_error``); >= 0 and finite.

Push coordinates in batches and actions are in DLAN's push-map frame ([K, S, S], see
``networks.dlan``); ``act`` also returns the image pixel of each push for the environment.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from hclm_jax.algorithms import bc, exploration, q_targets
from hclm_jax.algorithms.hrl_config import HIGH_LEVEL_PUSH, HRLConfig
from hclm_jax.networks import compiled_init, dlan, two_stream
from hclm_jax.networks.dlan import DLANConfig
from hclm_jax.workspace import DEPTH_MEAN, DEPTH_STD

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class HRLTrainConfig:
    """What the update needs: the network and the algorithm (frozen, hashable: a static arg).

    Attributes:
      dlan: DLAN architecture.
      hrl: HRL constants (gamma, tau, learning_rate, huber_delta, target_update_period, SEQ,
        exploration, replay).
    """

    dlan: DLANConfig = dataclasses.field(default_factory=DLANConfig)
    hrl: HRLConfig = dataclasses.field(default_factory=HRLConfig)

    def __post_init__(self):
        if not isinstance(self.dlan, DLANConfig):
            raise ValueError(f"HRLTrainConfig.dlan must be a DLANConfig, got {self.dlan!r}")
        if not isinstance(self.hrl, HRLConfig):
            raise ValueError(f"HRLTrainConfig.hrl must be an HRLConfig, got {self.hrl!r}")


@flax.struct.dataclass
class HRLTrainState:
    """Training state of DLAN.

    Attributes:
      params: online DLAN params (Flax "params" collection).
      target_params: target copy, refreshed every ``hrl.target_update_period`` updates.
      batch_stats: non-trainable collections other than params (the CLIP trunk's batch norm
        statistics, loaded and never updated); {} without CLIP.
      opt_state: Adam state (``bc.make_optimizer``: none for the frozen CLIP trunk).
      step: [] int32, gradient updates done.
    """

    params: Any
    target_params: Any
    batch_stats: Any
    opt_state: Any
    step: Array

    @property
    def variables(self) -> dict:
        """Online Flax variables, e.g. for ``act``."""
        return {"params": self.params, **self.batch_stats}

    @property
    def target_variables(self) -> dict:
        return {"params": self.target_params, **self.batch_stats}


@flax.struct.dataclass
class HRLBatch:
    """B transitions (network inputs from ``workspace.network_input``).

    Attributes:
      obs_tm1: [B, H, W, 6] float32 observation acted in.
      a_high: [B] int32 high-level action (``HIGH_LEVEL_PUSH`` / ``HIGH_LEVEL_PICK_PLACE``).
      push_k, push_u, push_v: [B] int32 executed push in the push-map frame (bin k, pixel (u, v)
        of map k); ignored for pick&place transitions (any in-map value, e.g. 0).
      is_random_push: [B] bool, the push was chosen by exploration (1 - Psi(a)).
      r_t: [B] float32 STP reward.
      done_t: [B] bool, o_t is terminal.
      obs_t: [B, H, W, 6] float32 next observation.
      weights: [B] float32 PER importance weights (ones without PER).
    """

    obs_tm1: Array
    a_high: Array
    push_k: Array
    push_u: Array
    push_v: Array
    is_random_push: Array
    r_t: Array
    done_t: Array
    obs_t: Array
    weights: Array


class HRLAction(NamedTuple):
    """Batched decision of ``act`` ([B] leaves).

    Attributes:
      high: ``exploration.HighLevelChoice`` (action, is_random).
      push: ``exploration.PushChoice`` (k, u, v in the push-map frame, is_random: TSUS's 1 - Psi).
      pixel: [B, 2] int32 image pixel (row, col) where the push starts: ``Action.p0``.
      rot: [B] int32 push bin of K (= push.k): ``Action.rot``.
      q_high: [B, 2] high-level Q values (for logging).
      q_push_max: [B] largest push Q over valid map pixels (the implicit-greedy selection).
    """

    high: exploration.HighLevelChoice
    push: exploration.PushChoice
    pixel: Array
    rot: Array
    q_high: Array
    q_push_max: Array


def make_optimizer(config: HRLTrainConfig, params) -> optax.GradientTransformation:
    """Adam(``hrl.learning_rate``) with the CLIP trunk frozen (``bc.make_optimizer``), over one
    flat vector if ``hrl.flat_optimizer``."""
    return bc.make_optimizer(config.hrl.learning_rate, params, config.hrl.flat_optimizer)


def init_train_state(key: Array, config: HRLTrainConfig, example_obs: Array,
                     variables: dict | None = None) -> HRLTrainState:
    """Initial ``HRLTrainState``.

    Args:
      key: PRNG key for ``DLAN.init`` (unused when ``variables`` is given).
      config: network and algorithm.
      example_obs: [B, H, W, 6] (shape only).
      variables: optional ready Flax variables of ``dlan.make_network(config.dlan)`` (e.g. a
        checkpoint, or a
        fast NumPy init in tests); otherwise ``DLAN.init`` under jit, then the CLIP weights of
        ``config.dlan.two_stream.clip_weights`` when ``use_clip``.
    """
    if variables is None:
        variables = dict(compiled_init.jitted_init(dlan.make_network(config.dlan))(
            key, jnp.zeros_like(example_obs)))
        if config.dlan.uses_clip:
            variables = two_stream.load_clip_weights(variables, config.dlan.two_stream)
    params = variables["params"]
    rest = {k: v for k, v in variables.items() if k != "params"}
    opt_state = make_optimizer(config, params).init(params)
    return HRLTrainState(params=params, target_params=jax.tree_util.tree_map(jnp.copy, params),
                         batch_stats=rest, opt_state=opt_state, step=jnp.zeros((), jnp.int32))


def _apply(params, batch_stats, obs, config: HRLTrainConfig) -> dlan.DLANOutput:
    return dlan.make_network(config.dlan).apply({"params": params, **batch_stats}, obs)


def touched_bins(push_k: Array, n_rotations: int) -> Array:
    """[B] executed push bins -> [B, 3] bins (k - 1, k, k + 1) mod K: every bin the SEQ target
    (``q_targets.seq_target``) can give a loss."""
    k = push_k.astype(jnp.int32)[:, None]
    return jnp.mod(k + jnp.arange(-1, 2, dtype=jnp.int32)[None], n_rotations)


def online_outputs(params, batch_stats, obs_tm1: Array, push_k: Array, config: HRLTrainConfig
                   ) -> tuple[Array, Array, Array]:
    """Online DLAN outputs of observations ``obs_tm1`` [B, H, W, 6] executed with push bins
    ``push_k`` [B] that a push transition's loss needs.

    Returns:
      q_push: [B, K, S, S] push maps; with ``hrl.online_rotations == "touched"`` (and K >= 3)
        only the bins of ``touched_bins`` are computed and every other bin is 0 (the SEQ mask is
        0 there, so the loss and its gradient are unchanged).
      q_high: [B, 2] high-level Q of the unrotated input.
      q_push_max: [B] max valid push Q over the computed bins (a logged diagnostic).
    """
    cfg = config.dlan
    variables = {"params": params, **batch_stats}
    module = dlan.make_network(cfg)
    k_total = cfg.n_rotations
    if config.hrl.online_rotations == "all" or k_total < 3:
        out = _apply(params, batch_stats, obs_tm1, config)
        q_max = jnp.max(dlan.invalid_to(out.q_push, cfg), axis=(1, 2, 3))
        return out.q_push, out.q_high, q_max
    bins = touched_bins(push_k, k_total)  # [B, 3]
    x_rot = dlan.rotate_inputs_for_bins(obs_tm1, bins, cfg)  # [B, 3, S, S, 6]
    maps = module.apply(variables, x_rot, method="from_rotated").q_push  # [B, 3, S, S]
    q_high = module.apply(variables, obs_tm1, method="q_high_only")
    b = maps.shape[0]
    q_push = jnp.zeros((b, *cfg.map_shape), maps.dtype).at[jnp.arange(b)[:, None], bins].set(maps)
    valid = dlan.valid_push_mask(cfg)[bins]  # [B, 3, S, S]
    q_max = jnp.max(jnp.where(valid, maps, -jnp.inf), axis=(1, 2, 3))
    return q_push, q_high, q_max


def _network_outputs(params, target_params, batch_stats, batch: "HRLBatch",
                     config: HRLTrainConfig) -> tuple:
    """Every network output ``hrl_loss`` reads: (online q_push [B, K, S, S], online q_high
    [B, 2], online q_push_max [B], target q_push [B, K, S, S], target q_high [B, 2], has_maps
    [B] bool: the transitions whose push maps were computed). Target outputs carry no gradient.

    ``hrl.push_maps == "batch"``: one batched pass, maps for every transition.
    ``"push-transitions"``: the transitions in turn (``jax.lax.map``); a push transition gets
    the ``online_outputs`` maps of o_tm1 and all K target maps of o_t, a pick&place one only the
    high-level head of both (its maps are zeros, which no term of its loss reads).
    """
    is_push = batch.a_high.astype(jnp.int32) == HIGH_LEVEL_PUSH
    if config.hrl.push_maps == "needed":
        return (*needed_outputs(params, target_params, batch_stats, batch, is_push, config),
                is_push)
    if config.hrl.push_maps == "batch":
        return (*push_transition_outputs(params, target_params, batch_stats, batch.obs_tm1,
                                         batch.obs_t, batch.push_k, config),
                jnp.ones_like(is_push))

    def one(item):
        obs_tm1, obs_t, push_k, push = item
        first = lambda outs: tuple(x[0] for x in outs)  # noqa: E731
        return jax.lax.cond(
            push,
            lambda _: first(push_transition_outputs(params, target_params, batch_stats,
                                                    obs_tm1[None], obs_t[None], push_k[None],
                                                    config)),
            lambda _: first(high_level_outputs(params, target_params, batch_stats, obs_tm1[None],
                                               obs_t[None], config)),
            None)

    outs = jax.lax.map(one, (batch.obs_tm1, batch.obs_t, batch.push_k.astype(jnp.int32), is_push))
    return (*outs, is_push)


def push_transition_outputs(params, target_params, batch_stats, obs_tm1: Array, obs_t: Array,
                            push_k: Array, config: HRLTrainConfig) -> tuple:
    """What a push transition's loss reads, for B of them ([B, H, W, 6] observations, [B] bins):
    (``online_outputs`` q_push, q_high, q_push_max of o_tm1; the target's K push maps and q_high of
    o_t, without gradient)."""
    t = jax.lax.stop_gradient(_apply(target_params, batch_stats, obs_t, config))
    return (*online_outputs(params, batch_stats, obs_tm1, push_k, config), t.q_push, t.q_high)


def needed_outputs(params, target_params, batch_stats, batch: "HRLBatch", is_push: Array,
                   config: HRLTrainConfig) -> tuple:
    """``push_maps="needed"``: ``push_transition_outputs``' five outputs for the batch, each
    push map computed only for the rows whose loss reads it (``run_needed``, ``update_chunk``
    rows per pass): the online maps of o_tm1 (``online_outputs``) for the push transitions
    ``is_push`` [B], the target network's K maps of o_t for the push transitions whose SEQ
    target bootstraps (``q_targets.bootstrap_weight`` != 0). Both high-level heads run on every
    row (``DLAN.q_high_only``). A map row never computed is 0: the push loss and TD error of a
    pick&place row are masked by X(a) = 0, and a non-bootstrapping row multiplies its
    max_a' Q_u(o_t, a') by 0."""
    module = dlan.make_network(config.dlan)
    chunk = config.hrl.update_chunk
    q_high = module.apply({"params": params, **batch_stats}, batch.obs_tm1, method="q_high_only")

    def online(obs, k):
        q_push, _, q_max = online_outputs(params, batch_stats, obs, k, config)
        return q_push, q_max

    q_push, q_max = run_needed(online, is_push, (batch.obs_tm1, batch.push_k.astype(jnp.int32)),
                               chunk)
    boots = is_push & (q_targets.bootstrap_weight(batch.r_t, batch.done_t, config.hrl.gamma) != 0)
    t_high = module.apply({"params": target_params, **batch_stats}, batch.obs_t,
                          method="q_high_only")
    t_push = run_needed(lambda obs: _apply(target_params, batch_stats, obs, config).q_push,
                        boots, (batch.obs_t,), chunk)
    return (q_push, q_high, q_max, jax.lax.stop_gradient(t_push), jax.lax.stop_gradient(t_high))


def run_needed(fn: Callable, need: Array, args: tuple, chunk: int):
    """``fn(*args)`` for the rows where ``need`` [B] is True, ``chunk`` rows per call, and
    differentiable (unlike ``map_needed``'s data-dependent loop).

    The needed rows go first (in row order); the ``ceil(B / chunk)`` chunks are unrolled, each
    a ``lax.cond`` that calls ``fn`` only when one of its rows is needed, so a batch where few
    rows need ``fn`` runs ``ceil(sum(need) / chunk)`` calls forward and backward.

    Args, Returns: as ``map_needed`` (rows never computed are zeros).
    """
    if chunk >= need.shape[0]:  # map_needed's one lax.cond, which differentiates
        return map_needed(fn, need, args, chunk)
    zeros = lambda spec: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), spec)  # noqa: E731
    order, rows, out = _needed_first(fn, need, args, chunk)
    need_sorted = jnp.concatenate([need, jnp.zeros((1,), bool)])[order]  # padding: not needed
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct((chunk, *x.shape[1:]), x.dtype), out)
    for start in range(0, order.shape[0], chunk):
        idx = order[start:start + chunk]
        part = jax.lax.cond(jnp.any(need_sorted[start:start + chunk]),
                            lambda idx=idx: fn(*rows(idx)), lambda: zeros(spec))
        out = jax.tree.map(lambda o, r, idx=idx: o.at[idx].set(r, mode="drop"), out, part)
    return out


def high_level_outputs(params, target_params, batch_stats, obs_tm1: Array, obs_t: Array,
                       config: HRLTrainConfig) -> tuple:
    """What a pick&place transition's loss reads, for B of them: the online and target
    high-level heads alone (``DLAN.q_high_only``), with zero push maps and q_push_max in
    ``push_transition_outputs``' layout."""
    module = dlan.make_network(config.dlan)
    q_high = module.apply({"params": params, **batch_stats}, obs_tm1, method="q_high_only")
    t_high = jax.lax.stop_gradient(module.apply({"params": target_params, **batch_stats}, obs_t,
                                                method="q_high_only"))
    zeros = jnp.zeros((obs_tm1.shape[0], *config.dlan.map_shape), jnp.float32)
    return (zeros, q_high.astype(jnp.float32), jnp.zeros((obs_tm1.shape[0],), jnp.float32),
            zeros, t_high.astype(jnp.float32))


def _transition_terms(q_push_tm1, q_high_tm1, q_push_t, q_high_t, k, u, v, a_high, is_random,
                      r_t, done_t, epoch, *, valid, config: HRLTrainConfig):
    """Losses and TD errors of one transition (unbatched; ``hrl_loss`` vmaps it)."""
    hrl = config.hrl
    chex.assert_rank([q_push_tm1, q_high_tm1, q_push_t, q_high_t], [3, 1, 3, 1])
    is_push = a_high == HIGH_LEVEL_PUSH
    max_q_t = jnp.max(jnp.where(valid, q_push_t, -jnp.inf))
    target, mask = q_targets.seq_target(k, u, v, r_t, max_q_t, done_t,
                                        map_shape=config.dlan.map_shape, gamma=hrl.gamma,
                                        config=hrl.effective_seq)
    mask = mask * valid
    loss_push = q_targets.push_loss(q_push_tm1, target, mask, is_push, hrl.huber_delta)
    td_push = jnp.where(is_push, q_targets.push_td_error(q_push_tm1, target, k, u, v), 0.0)
    if not hrl.learns_high_level:  # implicit-greedy / alternating: no high-level Q is learned
        gate = jnp.float32(0.0)
    elif hrl.use_tsus:
        gate = q_targets.tsus_gate(epoch, jnp.asarray(hrl.tau), is_push, is_random, r_t)
    else:
        gate = jnp.float32(1.0)
    always = jnp.logical_not(is_push) & hrl.pick_place_failure_bootstrap  # ours, off by default
    loss_high = q_targets.high_level_loss(q_high_tm1, a_high, r_t, done_t, q_high_t, gate,
                                          hrl.gamma, hrl.huber_delta, always)
    td_high = q_targets.high_level_td_error(q_high_tm1, a_high, r_t, done_t, q_high_t, hrl.gamma,
                                            always)
    return loss_push, loss_high, td_push, td_high, gate, is_push


def hrl_loss(params, target_params, batch_stats, batch: HRLBatch, epoch: Array,
             config: HRLTrainConfig) -> tuple[Array, dict]:
    """HRL loss of a batch (module docstring) -> (loss [], aux).

    Args:
      params: online DLAN params (differentiated).
      target_params: target DLAN params (no gradient).
      batch_stats: the other variable collections (``HRLTrainState.batch_stats``).
      batch: ``HRLBatch`` of B transitions.
      epoch: [] int, 0-based training epoch n (TSUS).
      config: network and algorithm.
    Returns:
      loss: [] float32.
      aux: dict with ``priorities`` [B], ``td_push`` [B], ``td_high`` [B], ``gate`` [B],
        ``loss_push`` [] and ``loss_high`` [] (weighted means over the batch), ``q_high`` [B, 2],
        ``q_push_max`` [B] (max valid online push Q of o_tm1; 0 where ``has_maps`` [B] is
        False: no maps were computed), ``is_push`` [B].
    """
    b = batch.a_high.shape[0]
    chex.assert_shape([batch.a_high, batch.push_k, batch.push_u, batch.push_v,
                       batch.is_random_push, batch.r_t, batch.done_t, batch.weights], (b,))
    (online_q_push, online_q_high, q_push_max, target_q_push, target_q_high,
     has_maps) = _network_outputs(params, target_params, batch_stats, batch, config)
    valid = dlan.valid_push_mask(config.dlan)
    terms = jax.vmap(functools.partial(_transition_terms, valid=valid, config=config),
                     in_axes=(0,) * 11 + (None,))(
        online_q_push, online_q_high, target_q_push, target_q_high, batch.push_k.astype(jnp.int32),
        batch.push_u.astype(jnp.int32), batch.push_v.astype(jnp.int32),
        batch.a_high.astype(jnp.int32), batch.is_random_push, batch.r_t, batch.done_t,
        jnp.asarray(epoch, jnp.int32))
    loss_push, loss_high, td_push, td_high, gate, is_push = terms
    w = jax.lax.stop_gradient(batch.weights.astype(jnp.float32))
    loss = jnp.mean(w * (loss_push + loss_high))
    priorities = jax.lax.stop_gradient(
        jnp.where(is_push, jnp.abs(td_push), 0.0) + gate * jnp.abs(td_high))
    aux = {"priorities": priorities, "td_push": td_push, "td_high": td_high, "gate": gate,
           "loss_push": jnp.mean(w * loss_push), "loss_high": jnp.mean(w * loss_high),
           "q_high": online_q_high, "q_push_max": jax.lax.stop_gradient(q_push_max),
           "has_maps": has_maps, "is_push": is_push}
    return loss, aux


@functools.partial(jax.jit, static_argnames=("config",))
def update_step(state: HRLTrainState, batch: HRLBatch, epoch: Array, config: HRLTrainConfig
                ) -> tuple[HRLTrainState, dict, Array]:
    """One Adam step on ``hrl_loss``, then the hard target update.

    The target params become the online params after every ``hrl.target_update_period``-th
    update (``optax.periodic_update`` on the new step count), i.e. after updates N, 2N, ...

    Returns:
      (new state, metrics: flat dict of [] float32 ``train/...``, priorities [B] >= 0).
    """
    grad_fn = jax.grad(hrl_loss, has_aux=True)
    grads, aux = grad_fn(state.params, state.target_params, state.batch_stats, batch, epoch, config)
    loss = aux["loss_push"] + aux["loss_high"]
    updates, opt_state = make_optimizer(config, state.params).update(grads, state.opt_state,
                                                                     state.params)
    params = optax.apply_updates(state.params, updates)
    step = state.step + 1
    target_params = optax.periodic_update(params, state.target_params, step,
                                          config.hrl.target_update_period)
    n_push = jnp.sum(aux["is_push"].astype(jnp.float32))
    metrics = {
        "train/loss": loss,
        "train/loss_push": aux["loss_push"],
        "train/loss_high": aux["loss_high"],
        "train/grad_norm": optax.tree.norm(grads),
        "train/push_fraction": n_push / aux["is_push"].shape[0],
        # rows whose target push maps enter the loss (push_maps="needed" computes only these)
        "train/bootstrap_push_fraction": jnp.mean(
            (aux["is_push"] & (q_targets.bootstrap_weight(batch.r_t, batch.done_t,
                                                          config.hrl.gamma) != 0))
            .astype(jnp.float32)),
        "train/tsus_gate_mean": jnp.mean(aux["gate"]),
        "train/abs_td_push": jnp.sum(jnp.abs(aux["td_push"])) / jnp.maximum(n_push, 1.0),
        "train/abs_td_high": jnp.mean(jnp.abs(aux["td_high"])),
        "train/q_high_mean": jnp.mean(aux["q_high"]),
        "train/q_push_max": (jnp.sum(jnp.where(aux["has_maps"], aux["q_push_max"], 0.0))
                             / jnp.maximum(jnp.sum(aux["has_maps"].astype(jnp.float32)), 1.0)),
    }
    new_state = state.replace(params=params, target_params=target_params, opt_state=opt_state,
                              step=step)
    return new_state, metrics, aux["priorities"]


def _decide(key, q_push, q_high, height, epsilon_high, epsilon_push, *, valid,
            config: HRLTrainConfig) -> tuple[exploration.HighLevelChoice, exploration.PushChoice]:
    key_high, key_push = jax.random.split(key)
    high = exploration.select_high_level(key_high, q_high, epsilon_high)
    return high, _decide_push(key_push, q_push, height, epsilon_push, valid=valid, config=config)


def _decide_push(key_push, q_push, height, epsilon_push, *, valid,
                 config: HRLTrainConfig) -> exploration.PushChoice:
    exp_cfg = config.hrl.exploration
    allowed = valid
    if exp_cfg.random_push_on_objects:
        heights = dlan.image_to_push_frames(height, config.dlan, 0.0)
        allowed = valid & exploration.object_mask(heights, exp_cfg.object_height_threshold)
        # No object anywhere: random pushes anywhere in the image (not in the padding).
        allowed = jnp.where(jnp.any(allowed), allowed, valid)
    return exploration.select_push(key_push, jnp.where(valid, q_push, -jnp.inf), epsilon_push,
                                   allowed)


@functools.partial(jax.jit, static_argnames=("config",))
def act(variables: dict, key: Array, obs: Array, epsilon_high: Array, epsilon_push: Array,
        config: HRLTrainConfig) -> HRLAction:
    """Epsilon-greedy decisions for a batch of observations (greedy when both epsilons are 0).

    The greedy push is the argmax of DLAN's push maps over valid map pixels (those showing the
    image); random pushes start on object pixels when ``exploration.random_push_on_objects``
    (heights recovered from the input's height channel), else anywhere in the image.

    Args:
      variables: online Flax variables (``HRLTrainState.variables``).
      key: PRNG key (split per observation).
      obs: [B, H, W, 6] network input.
      epsilon_high, epsilon_push: [] exploration probabilities.
      config: network and algorithm.
    Returns:
      ``HRLAction`` with [B] leaves.
    """
    out = dlan.make_network(config.dlan).apply(variables, obs)
    height = obs[..., 3] * DEPTH_STD + DEPTH_MEAN  # undo workspace.normalize_height
    keys = jax.random.split(key, obs.shape[0])
    valid = dlan.valid_push_mask(config.dlan)
    high, push = jax.vmap(functools.partial(_decide, valid=valid, config=config),
                          in_axes=(0, 0, 0, 0, None, None))(
        keys, out.q_push, out.q_high, height, jnp.asarray(epsilon_high, jnp.float32),
        jnp.asarray(epsilon_push, jnp.float32))
    row, col, _ = dlan.map_to_image_pixel(push.k, push.u, push.v, config.dlan)
    q_push_max = jnp.max(dlan.invalid_to(out.q_push, config.dlan), axis=(1, 2, 3))
    return HRLAction(high=high, push=push, pixel=jnp.stack([row, col], axis=-1), rot=push.k,
                     q_high=out.q_high, q_push_max=q_push_max)


# -- acting on the worlds that need each network (``HRLConfig.act_chunk``, issue 12) -------------

def map_needed(fn: Callable, need: Array, args: tuple, chunk: int):
    """``fn(*args)`` for the rows where ``need`` [B] is True, ``chunk`` rows at a time.

    The needed rows go first (in row order) and run in ``ceil(sum(need) / chunk)`` calls of
    ``fn`` on ``chunk`` rows each, a ``lax.fori_loop`` whose trip count is data-dependent, so a
    batch where few rows need ``fn`` does little work (one compiled body of ``chunk`` rows).
    With ``chunk >= B`` it is one ``lax.cond``: ``fn`` on all B rows if any needs it, else
    nothing. (A loop would not do there: its one chunk's rows would not depend on the loop
    counter, and XLA hoists such loop-invariant work out of the loop, running it always.)

    Args:
      fn: batched function of ``args`` (pytrees of [chunk, ...] leaves) to a pytree of
        [chunk, ...] leaves; rows must not depend on each other.
      need: [B] bool.
      args: tuple of pytrees with [B, ...] leaves.
      chunk: rows per call, >= 1.
    Returns:
      ``fn``'s outputs at [B, ...]: computed where ``need`` (and in the other rows that share
      the last chunk), zeros in the rows never computed.
    """
    b = need.shape[0]
    if chunk >= b:  # one pass over the whole batch, or none: a real branch
        zeros = lambda: jax.tree.map(  # noqa: E731
            lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(lambda a: fn(*a), args))
        return jax.lax.cond(jnp.any(need), lambda: fn(*args), zeros)
    order, rows, out = _needed_first(fn, need, args, chunk)
    n_calls = (jnp.sum(need, dtype=jnp.int32) + chunk - 1) // chunk

    def body(i, out):
        idx = jax.lax.dynamic_slice_in_dim(order, i * chunk, chunk)
        return jax.tree.map(lambda o, r: o.at[idx].set(r, mode="drop"), out, fn(*rows(idx)))

    return jax.lax.fori_loop(0, n_calls, body, out)


def _needed_first(fn: Callable, need: Array, args: tuple, chunk: int):
    """What ``map_needed`` and ``run_needed`` share: (order [ceil(B / chunk) * chunk] int32, the
    needed rows first in row order, padded with the out-of-range row B; ``rows(idx)``, the
    ``args`` rows ``idx`` with B read as B - 1, whose result the scatter drops; the [B, ...]
    zeros of ``fn``'s outputs)."""
    b = need.shape[0]
    order = jnp.argsort(~need, stable=True).astype(jnp.int32)
    order = jnp.concatenate([order, jnp.full((-b % chunk,), b, jnp.int32)])

    def rows(idx):
        idx = jnp.minimum(idx, b - 1)
        return jax.tree.map(lambda a: a[idx], args)

    spec = jax.eval_shape(lambda a: fn(*a), rows(order[:chunk]))
    out = jax.tree.map(lambda x: jnp.zeros((b, *x.shape[1:]), x.dtype), spec)
    return order, rows, out


def _per_world_keys(key: Array, b: int) -> tuple[Array, Array]:
    """``act``'s per-observation (high-level key, push key), [B] each."""
    pairs = jax.vmap(jax.random.split)(jax.random.split(key, b))
    return pairs[:, 0], pairs[:, 1]


def act_high(variables: dict, key: Array, obs: Array, epsilon_high: Array,
             epsilon_push: Array, config: HRLTrainConfig
             ) -> tuple[exploration.HighLevelChoice, Array, Array]:
    """The first half of ``act`` with its random draws: the high-level choice from one
    unrotated pass (``DLAN.q_high_only``) and whether each push would explore.

    Args: as ``act``.
    Returns:
      (high [B] ``HighLevelChoice``, push_is_random [B] bool: ``act``'s ``push.is_random``,
      q_high [B, 2]).
    """
    q_high = dlan.make_network(config.dlan).apply(variables, obs, method="q_high_only")
    key_high, key_push = _per_world_keys(key, obs.shape[0])
    eps_h = jnp.asarray(epsilon_high, jnp.float32)
    high = jax.vmap(exploration.select_high_level, in_axes=(0, 0, None))(key_high, q_high, eps_h)
    is_random = jax.vmap(exploration.push_explores, in_axes=(0, None))(
        key_push, jnp.asarray(epsilon_push, jnp.float32))
    return high, is_random, q_high


def act_push(variables: dict, key: Array, obs: Array, epsilon_push: Array, need: Array,
             chunk: int, config: HRLTrainConfig) -> tuple[exploration.PushChoice, Array]:
    """The second half of ``act``: push maps only where ``need`` [B] (``map_needed``, ``chunk``
    observations per pass), then ``act``'s push choice with the same key.

    A row with ``need`` False gets zero maps: its choice is right only if it explores (pass
    ``need = executes a push & ~push_is_random`` from ``act_high``).

    Returns:
      (push [B] ``PushChoice``, pixel [B, 2] image pixel where the push starts).
    """
    net = dlan.make_network(config.dlan)
    q_push = map_needed(lambda x: net.apply(variables, x).q_push, need, (obs,), chunk)
    height = obs[..., 3] * DEPTH_STD + DEPTH_MEAN
    _, key_push = _per_world_keys(key, obs.shape[0])
    push = jax.vmap(functools.partial(_decide_push, valid=dlan.valid_push_mask(config.dlan),
                                      config=config), in_axes=(0, 0, 0, None))(
        key_push, q_push, height, jnp.asarray(epsilon_push, jnp.float32))
    row, col, _ = dlan.map_to_image_pixel(push.k, push.u, push.v, config.dlan)
    return push, jnp.stack([row, col], axis=-1)
