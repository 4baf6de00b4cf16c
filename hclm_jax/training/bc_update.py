"""BC train state, networks and the jitted update (paper IV-F): ``TrainState`` (pick and place
``NetState``: params, non-trained collections, optimizer state), ``make_networks``,
``init_train_state`` / ``abstract_train_state``, ``update_step`` (Ravens augmentation, softmax
cross-entropy of the one-hot demo label, Adam) and ``make_chunk_fn`` (``n`` updates on batches
drawn from the transitions on the device). ``bc_train`` re-exports every name.

Several seeds in one run (``TrainConfig.seeds``): the train states of the seeds are stacked
along a leading seed axis [S, ...] (``stack_seeds``; ``seed_slice`` takes one back) and
``make_chunk_fn(..., n_seeds=S)`` vmaps the update over that axis and the per-seed keys, the
transitions shared by all seeds.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import optax
from flax import struct

from hclm_jax import sharding, workspace
from hclm_jax.algorithms import bc
from hclm_jax.networks import transporter
from hclm_jax.networks.transporter import PickNet, PlaceNet, TransporterConfig

from hclm_jax.training.bc_config import TRANSITION_KEYS, TrainConfig


# -- train state and networks -----------------------------------------------------------------

@struct.dataclass
class NetState:
    """One net: params (trained; frozen CLIP leaves included), ``extra`` variable collections
    (e.g. the CLIP trunk's ``batch_stats``; never updated) and its optimizer state."""

    params: Any
    extra: Any
    opt_state: Any


@struct.dataclass
class TrainState:
    pick: NetState
    place: NetState
    step: jax.Array  # int32 []


@dataclasses.dataclass(frozen=True)
class Networks:
    """The two modules and their optimizers (static: bound into jitted functions)."""

    pick: PickNet
    place: PlaceNet
    pick_opt: optax.GradientTransformation
    place_opt: optax.GradientTransformation


def _split_variables(variables) -> tuple[Any, dict]:
    variables = dict(variables)
    params = variables.pop("params")
    return params, variables


def _example_inputs(config: TransporterConfig, batch_size: int = 1):
    x = jnp.zeros((batch_size, *config.image_shape, 6), jnp.float32)
    return x, jnp.zeros((batch_size, 2), jnp.int32)


def make_networks(config: TransporterConfig, learning_rate: float,
                  flat_optimizer: bool = False) -> Networks:
    """Modules and Adam optimizers (frozen CLIP leaves get ``set_to_zero``; one flat Adam per
    network if ``flat_optimizer``: ``bc.make_optimizer``)."""
    pick, place = PickNet(config), PlaceNet(config)
    x, p = _example_inputs(config)
    key = jax.random.key(0)
    pick_params = jax.eval_shape(pick.init, key, x)["params"]
    place_params = jax.eval_shape(place.init, key, x, p)["params"]
    return Networks(pick, place, bc.make_optimizer(learning_rate, pick_params, flat_optimizer),
                    bc.make_optimizer(learning_rate, place_params, flat_optimizer))


def default_init(module, key, load_clip: bool = True) -> dict:
    """``transporter.init_variables`` (jit(module.init), then the CLIP weights if configured)."""
    return transporter.init_variables(module, key, load_clip=load_clip)


def init_train_state(nets: Networks, key: jax.Array, load_clip: bool = True,
                     init_fn: Callable | None = None) -> TrainState:
    """Fresh train state. ``init_fn(module, key, load_clip) -> variables`` defaults to
    ``default_init``; tests pass a fast NumPy initialiser."""
    init_fn = default_init if init_fn is None else init_fn
    k_pick, k_place = jax.random.split(key)
    states = []
    for module, opt, k in ((nets.pick, nets.pick_opt, k_pick), (nets.place, nets.place_opt, k_place)):
        params, extra = _split_variables(init_fn(module, k, load_clip))
        states.append(NetState(params=params, extra=extra, opt_state=opt.init(params)))
    return TrainState(pick=states[0], place=states[1], step=jnp.int32(0))


def _traced_init(module, key, load_clip):
    del load_clip
    x, p = _example_inputs(module.config)
    return module.init(key, x) if isinstance(module, PickNet) else module.init(key, x, p)


def abstract_train_state(nets: Networks, n_seeds: int = 0) -> TrainState:
    """Shapes and dtypes of a train state (the restore target of a checkpoint); nothing is
    computed or loaded. ``n_seeds`` > 0: the seed-stacked state of a several-seed run, every
    leaf [n_seeds, ...] (``stack_seeds``)."""
    one = jax.eval_shape(lambda k: init_train_state(nets, k, False, _traced_init),
                         jax.random.key(0))
    if n_seeds <= 0:
        return one
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct((n_seeds, *a.shape), a.dtype), one)


def _variables(net_state: NetState) -> dict:
    return {"params": net_state.params, **net_state.extra}


# -- the update -------------------------------------------------------------------------------------

def preprocess(bc_config: bc.BCConfig, batch: Mapping[str, jax.Array], key: jax.Array):
    """Augment (if configured) and normalise a batch of transitions.

    Args:
      batch: rgb uint8 [B, H, W, 3], height float [B, H, W], p0/p1 int [B, 2], rot int [B].
    Returns:
      (x [B, H, W, 6] float32 network input, p0 [B, 2], p1 [B, 2], rot [B], applied [B] bool).
    """
    rgb, height = batch["rgb"], batch["height"].astype(jnp.float32)
    p0, p1 = batch["p0"].astype(jnp.int32), batch["p1"].astype(jnp.int32)
    b = rgb.shape[0]
    if bc_config.augment:
        keys = jax.random.split(key, b)
        pixels = jnp.stack([p0, p1], axis=1)  # [B, 2 labels, 2]
        images, pixels, _, applied = jax.vmap(
            lambda k, im, px: bc.augment(k, im, px, bc_config.augmentation))(
                keys, {"rgb": rgb, "height": height}, pixels)
        rgb, height, p0, p1 = images["rgb"], images["height"], pixels[:, 0], pixels[:, 1]
    else:
        applied = jnp.zeros((b,), bool)
    return workspace.network_input(rgb, height), p0, p1, batch["rot"].astype(jnp.int32), applied


def _net_update(module, opt, net_state: NetState, loss_fn):
    def f(params):
        return loss_fn(module, {"params": params, **net_state.extra})

    (loss, acc), grads = jax.value_and_grad(f, has_aux=True)(net_state.params)
    updates, opt_state = opt.update(grads, net_state.opt_state, net_state.params)
    params = optax.apply_updates(net_state.params, updates)
    return net_state.replace(params=params, opt_state=opt_state), loss, acc


def _ce_and_accuracy(logits, pixel, rot):
    """Mean softmax CE over the batch and the fraction whose argmax is the label."""
    loss = jnp.mean(jax.vmap(bc.action_loss)(logits, pixel, rot))
    pred_px, pred_rot = jax.vmap(bc.argmax_action)(logits)
    acc = jnp.mean(jnp.all(pred_px == pixel, axis=-1) & (pred_rot == rot))
    return loss, acc


def update_step(nets: Networks, bc_config: bc.BCConfig, state: TrainState,
                batch: Mapping[str, jax.Array], key: jax.Array) -> tuple[TrainState, dict]:
    """One BC update of pick and place on ``batch`` ([B, ...] transitions, ``preprocess``).

    Pick loss: CE of PickNet logits [B, 1, H, W] against (p0, bin 0); place loss: CE of PlaceNet
    logits [B, R, H, W] (crops around the demo pick p0) against (p1, rot). Returns the new state
    and {"loss_pick", "loss_place", "acc_pick", "acc_place", "augment_applied"} (batch means,
    before the update).
    """
    x, p0, p1, rot, applied = preprocess(bc_config, batch, key)
    x, p0, p1, rot = sharding.constrain_worlds((x, p0, p1, rot))  # samples over the devices
    zero_rot = jnp.zeros_like(rot)
    pick, loss_pick, acc_pick = _net_update(
        nets.pick, nets.pick_opt, state.pick,
        lambda m, v: _ce_and_accuracy(m.apply(v, x), p0, zero_rot))
    place, loss_place, acc_place = _net_update(
        nets.place, nets.place_opt, state.place,
        lambda m, v: _ce_and_accuracy(m.apply(v, x, p0), p1, rot))
    new_state = TrainState(pick=pick, place=place, step=state.step + 1)
    return new_state, {"loss_pick": loss_pick, "loss_place": loss_place, "acc_pick": acc_pick,
                       "acc_place": acc_place, "augment_applied": jnp.mean(applied)}


def sample_batch(data: Mapping[str, jax.Array], key: jax.Array, batch_size: int) -> dict:
    """``batch_size`` transitions drawn uniformly with replacement from ``data`` [N, ...]."""
    n = data["p0"].shape[0]
    idx = jax.random.randint(key, (batch_size,), 0, n)
    return {k: data[k][idx] for k in TRANSITION_KEYS}


def train_chunk(nets: Networks, bc_config: bc.BCConfig, batch_size: int, n_steps: int,
                state: TrainState, data: Mapping[str, jax.Array], key: jax.Array):
    """``n_steps`` updates under ``lax.scan``; returns (state, mean metrics of the chunk)."""
    def body(st, k):
        return sampled_update(nets, bc_config, batch_size, st, data, k)

    state, ms = jax.lax.scan(body, state, jax.random.split(key, n_steps))
    return state, jax.tree_util.tree_map(jnp.mean, ms)


def sampled_update(nets: Networks, bc_config: bc.BCConfig, batch_size: int, state: TrainState,
                   data: Mapping[str, jax.Array], key: jax.Array):
    """One update on a batch drawn with ``key`` (the body of ``train_chunk``)."""
    k_batch, k_aug = jax.random.split(key)
    return update_step(nets, bc_config, state, sample_batch(data, k_batch, batch_size), k_aug)


def stack_seeds(trees) -> Any:
    """Per-seed pytrees of equal structure -> one pytree of arrays [S, ...]."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def seed_slice(tree: Any, i: int) -> Any:
    """Seed ``i`` of a seed-stacked pytree [S, ...]."""
    return jax.tree.map(lambda x: x[i], tree)


def make_chunk_fn(nets: Networks, config: TrainConfig, n_steps: int | None = None,
                  n_seeds: int = 0):
    """``(state, data, key) -> (state, mean metrics)`` of ``n_steps`` (``log_every``) updates;
    the input state's buffers are donated.

    ``n_seeds`` > 0: ``state`` is seed-stacked [S, ...] and ``key`` is S keys [S] (raw keys:
    [S, 2]); each seed's updates use its key as the unstacked chunk would, the transitions are
    shared, and the metrics are per seed [S].

    With ``config.scan_chunks`` the chunk is one jitted ``train_chunk`` (``lax.scan``); without
    (the default) a Python loop calls one jitted update per step with the same keys
    (``split(key, n)``), so both give the same updates. The loop exists because XLA:CPU ran the
    update 6.7x slower inside the scan's while loop than as its own program (0.43 s vs 2.9 s per
    update, cpu preset, 2 cores; docs/design-notes.md "cpu preset")."""
    n = config.log_every if n_steps is None else n_steps
    # Over seeds: vmap over the state and key, not the transitions.
    per_seed = (lambda f: jax.vmap(f, in_axes=(0, None, 0))) if n_seeds else (lambda f: f)
    if config.scan_chunks:
        return jax.jit(per_seed(functools.partial(train_chunk, nets, config.bc,
                                                  config.batch_size, n)), donate_argnums=(0,))
    one = jax.jit(per_seed(functools.partial(sampled_update, nets, config.bc, config.batch_size)),
                  donate_argnums=(0,))

    def chunk(state, data, key):
        ms = []
        if n_seeds:  # [n, S] keys: step i updates every seed with its own i-th key
            keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, n))(key), 0, 1)
        else:
            keys = jax.random.split(key, n)
        for k in keys:
            state, m = one(state, data, k)
            ms.append(m)
        return state, jax.tree_util.tree_map(lambda *v: jnp.mean(jnp.stack(v), axis=0), *ms)

    return chunk
