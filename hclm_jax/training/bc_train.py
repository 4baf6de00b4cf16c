"""Behaviour cloning of the pick and place options (issue 4; paper IV-F; DESIGN section 8).

Pieces, each usable alone:

- ``TrainConfig`` and ``preset_config(preset, task, method)``: typed run settings; presets
  ``small`` (a CPU smoke run of the whole pipeline), ``cpu`` (a real run on a 2-core CPU) and
  ``default`` (the paper's sizes, one GPU).
- ``TrainState``: pick and place ``NetState`` (params, non-trained variable collections, optimizer
  state) and the step.
- ``update_step``: one BC update of both nets on a batch of demo transitions [B, ...]: Ravens
  augmentation (``algorithms.bc.augment``, vmapped), softmax cross-entropy over pixels x
  rotations of the one-hot demo label (``bc.action_loss``, vmapped, averaged over the batch),
  Adam (``bc.make_optimizer``: lr 1e-4, frozen CLIP trunk). ``make_chunk_fn`` runs ``n`` of
  them (a Python loop of one jitted update, or one ``lax.scan`` with ``scan_chunks``) sampling
  batches uniformly (with replacement) from the transitions held on the device.
- ``TransporterAgent``: greedy policy from observations (pick = argmax pixel of the attention
  logits, place = argmax pixel x rotation of the transport logits given that pick), usable as a
  rollout policy ``policy(key, state) -> (Action, valid)``.
- ``make_train(config, data, ...)``: returns ``train(key)``; the updates run in chunks of
  ``log_every`` steps; metrics are written at chunk boundaries, and at validation
  boundaries (validation success rate on the clean task, orbax checkpoint keeping the best by
  validation success and the latest). A killed run resumes from its latest checkpoint.
- ``run_experiment``: collect demos if missing -> train -> test the best checkpoint on test
  seeds -> ``results.json`` (the body of ``python -m experiments.train``).

Batch size: Ravens trains with batch 1 (40k iterations for 100 demos); here it is a config field.
Each chunk's key is ``fold_in(train_key, first step of the chunk)``, so a resumed run draws the
same batches and augmentations as an uninterrupted one.
"""
from __future__ import annotations

import dataclasses
import functools
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.networks import transporter
from hclm_jax.networks.resnet import ResNet43Config
from hclm_jax.networks.transporter import PickNet, PlaceNet, TransporterConfig
from hclm_jax.networks.two_stream import TwoStreamConfig
from hclm_jax.training import checkpoints, curves, metrics as metrics_lib, presets
from hclm_jax.training.presets import PRESETS

METHODS = ("transporter", "two-stream")
BEST_METRIC = "eval/success_rate"
CPU_WIDTH = 16  # network width of the ``cpu`` preset (docs/design-notes.md "cpu preset")
# Adam step of the ``cpu`` preset: 10x Ravens' 1e-4, for 20x fewer updates of a 4x narrower net
# (at 1e-4 a Transporter reached 66 % on block-insertion in 2000 updates; measured in
# docs/design-notes.md "cpu preset").
CPU_LEARNING_RATE = 1e-3
TRANSITION_KEYS = ("rgb", "height", "p0", "p1", "rot")


# -- config ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """BC run settings.

    Attributes:
      task: clean task name (``hclm_jax.env.tasks.names()``); validation and test run on it.
      method: "transporter" (ResNet43 backbone) or "two-stream" (HCLM's two-stream backbone).
      network: pick/place network settings (backbone must match ``method``).
      bc: learning rate (Ravens/paper 1e-4) and augmentation.
      n_demos: demo episodes trained on (the first ``n_demos`` of the dataset). Paper/Ravens: 100.
      steps: BC updates of each net.
      batch_size: transitions per update (Ravens: 1).
      log_every: updates per jitted chunk; train metrics are written after each chunk.
      eval_every: updates between validations (and checkpoints); a multiple of ``log_every``.
      eval_episodes: validation episodes (validation seeds) per validation; 0 skips validation
        and the latest checkpoint is also the best. DESIGN: 100.
      test_episodes: test episodes (test seeds) of the final test. Paper: 100.
      rollout_batch_size: episodes run at once in validation and test.
      seed: seed of parameter init, batch sampling and augmentation.
      time_budget_s: wall-clock seconds of training (this process, compilation included) after
        which the run validates, checkpoints and stops early, before ``steps``; the test still
        runs. 0 (default) = no budget. Ours, for fixed-length GPU sessions.
      scan_chunks: run each chunk of ``log_every`` updates as one ``lax.scan`` program (True)
        or as a Python loop of jitted updates (False, default: XLA:CPU ran the update 6.7x
        slower inside a scan; ``make_chunk_fn``). Both draw the same batches. Ours.
      preset: the name of the preset the settings started from (``preset_config``; "custom"
        otherwise): a label for results.json and the report, nothing reads it.
      compare_untrained: after the test, also run the untrained networks (the run's initial
        weights) on the same test episodes, so that results.json and the CLI say what training
        changed. Ours; on in the ``cpu`` preset.
    """

    task: str = "block-insertion"
    method: str = "transporter"
    network: TransporterConfig = dataclasses.field(default_factory=TransporterConfig)
    bc: bc.BCConfig = dataclasses.field(default_factory=bc.BCConfig)
    n_demos: int = 100
    steps: int = 6000
    batch_size: int = 8
    log_every: int = 100
    eval_every: int = 1000
    eval_episodes: int = 100
    test_episodes: int = 100
    rollout_batch_size: int = 50
    seed: int = 0
    time_budget_s: float = 0.0
    scan_chunks: bool = False
    preset: str = "custom"
    compare_untrained: bool = False

    def __post_init__(self):
        if not isinstance(self.preset, str):
            raise ValueError(f"TrainConfig.preset must be a string, got {self.preset!r}")
        for name in ("scan_chunks", "compare_untrained"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TrainConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; valid methods: {', '.join(METHODS)}")
        want = "resnet43" if self.method == "transporter" else "two_stream"
        if self.network.backbone != want:
            raise ValueError(f"method {self.method!r} needs network.backbone={want!r}, "
                             f"got {self.network.backbone!r}")
        for name in ("n_demos", "steps", "batch_size", "log_every", "eval_every",
                     "rollout_batch_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive int, got {v!r}")
        for name in ("eval_episodes", "test_episodes", "seed"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"TrainConfig.{name} must be an int >= 0, got {v!r}")
        if not isinstance(self.time_budget_s, (int, float)) or self.time_budget_s < 0:
            raise ValueError(f"TrainConfig.time_budget_s must be a number >= 0, got "
                             f"{self.time_budget_s!r}")
        if self.eval_every % self.log_every:
            raise ValueError(f"eval_every ({self.eval_every}) must be a multiple of log_every "
                             f"({self.log_every})")
        if self.steps % self.log_every:
            raise ValueError(f"steps ({self.steps}) must be a multiple of log_every ({self.log_every})")

    def checkpoint_config(self) -> dict:
        """What a checkpoint must agree with to be resumed or evaluated: everything that
        defines the networks, the optimizer and the data (not the step budget or eval sizes),
        and the preset's name (so that an evaluation of the checkpoint can label its result)."""
        keep = ("task", "method", "network", "bc", "n_demos", "batch_size", "seed", "preset")
        return {k: checkpoints.to_jsonable(getattr(self, k)) for k in keep}


def network_config(method: str, preset: str = "default", clip_weights: str | None = None,
                   image_shape=workspace.IMAGE_SHAPE) -> TransporterConfig:
    """Network settings of a method and preset.

    ``default`` uses the published widths (ResNet43 width 64; two-stream: CLIP RN50 if
    ``clip_weights`` is given, else the lighter RGB encoder of width 32, decoder 64, depth 64).
    ``small`` uses width 4 everywhere and a 16 x 16 place crop (pad 8) instead of Ravens'
    64 x 64 (pad 32): a smoke run, not a model. ``cpu`` (a real model for a 2-core CPU,
    chosen by measurement: docs/design-notes.md "cpu preset") keeps the structure (two streams,
    36 place rotations, transport crop correlation) at half resolution (``downsample=2``: 160 x 80
    pixels of 6.25 mm, so the 32 x 32 crop, pad 16, covers Ravens' 20 cm crop), width 16
    everywhere, and the FFT correlation (``correlation="fft"``). The transport cross-correlation costs
    (H + 2 pad)(W + 2 pad) crop^2 K R multiply-adds per sample (38 GFLOP forward at 64 x 64 and
    36 rotations), minutes per update on a loaded 2-core CPU; 16 x 16 cuts it 16-fold.
    On a GPU the ``default`` preset computes in bfloat16 (float32 parameters and losses) and
    every preset runs the "conv" correlation at the backend's default precision
    (``presets.compute_dtype``, ``presets.correlation_precision``; issue 12 item 3).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    use_clip = clip_weights is not None
    if preset == "small":
        resnet = ResNet43Config(width=4)
        ts = TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights, rgb_width=4,
                             decoder_width=4, depth_width=4)
    elif preset == "cpu":
        resnet = ResNet43Config(width=CPU_WIDTH)
        ts = TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights, rgb_width=CPU_WIDTH,
                             decoder_width=CPU_WIDTH, depth_width=CPU_WIDTH)
    else:
        dtype = presets.compute_dtype(preset)
        resnet = ResNet43Config(dtype=dtype)
        ts = TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights, dtype=dtype)
    backbone = "resnet43" if method == "transporter" else "two_stream"
    crop = {"small": {"crop_size": 16, "pad": 8},
            "cpu": {"crop_size": 32, "pad": 16, "downsample": 2, "correlation": "fft"}}.get(preset, {})
    return TransporterConfig(backbone=backbone, resnet=resnet, two_stream=ts,
                             image_shape=tuple(image_shape),
                             correlation_precision=presets.correlation_precision(), **crop)


def preset_config(preset: str = "default", task: str = "block-insertion",
                  method: str = "transporter", clip_weights: str | None = None,
                  **overrides) -> TrainConfig:
    """``TrainConfig`` of a preset, with field overrides (None values are ignored).

    - ``default`` (one GPU): 100 demos, 6000 updates at batch 8 (48k samples, about Ravens'
      40k iterations at batch 1), validation of 100 episodes every 1000 updates, test of 100.
    - ``small`` (CPU smoke run): width-4 networks, 2 demos, 20 updates at batch 2, validation
      of 2 episodes every 10 updates, test of 2 episodes.
    - ``cpu`` (a real run on a 2-core CPU, about 20-30 minutes with demos and test): the ``cpu``
      networks, 10 demos, Adam lr ``CPU_LEARNING_RATE`` (1e-3), batch 1 (Ravens'), 2000
      updates (transporter) or 1500 (two-stream, 1.7x the cost per update), validation of 20
      episodes every 500 updates, test of 100, episodes one at a time (batch 1 is the fastest
      on CPU), and the untrained networks on the same test episodes.
    """
    net = network_config(method, preset, clip_weights)
    overrides = {"preset": preset, **overrides}
    if preset == "cpu":
        base = TrainConfig(task=task, method=method, network=net, n_demos=10,
                           bc=bc.BCConfig(learning_rate=CPU_LEARNING_RATE),
                           steps=2000 if method == "transporter" else 1500, batch_size=1,
                           log_every=100, eval_every=500, eval_episodes=20, test_episodes=100,
                           rollout_batch_size=1, compare_untrained=True)
    elif preset == "small":
        base = TrainConfig(task=task, method=method, network=net, n_demos=2, steps=20,
                           batch_size=2, log_every=10, eval_every=10, eval_episodes=2,
                           test_episodes=2, rollout_batch_size=2)
    else:
        base = TrainConfig(task=task, method=method, network=net)
    return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})


def config_from_checkpoint(directory) -> TrainConfig:
    """A ``TrainConfig`` rebuilt from a checkpoint directory's ``config.json`` (step budget and
    evaluation sizes take their defaults)."""
    return checkpoints.from_jsonable(TrainConfig, checkpoints.load_config(directory))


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


def make_networks(config: TransporterConfig, learning_rate: float) -> Networks:
    """Modules and Adam optimizers (frozen CLIP leaves get ``set_to_zero``)."""
    pick, place = PickNet(config), PlaceNet(config)
    x, p = _example_inputs(config)
    key = jax.random.key(0)
    pick_params = jax.eval_shape(pick.init, key, x)["params"]
    place_params = jax.eval_shape(place.init, key, x, p)["params"]
    return Networks(pick, place, bc.make_optimizer(learning_rate, pick_params),
                    bc.make_optimizer(learning_rate, place_params))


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


def abstract_train_state(nets: Networks) -> TrainState:
    """Shapes and dtypes of a train state (the restore target of a checkpoint); nothing is
    computed or loaded."""
    return jax.eval_shape(lambda k: init_train_state(nets, k, False, _traced_init),
                          jax.random.key(0))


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


def make_chunk_fn(nets: Networks, config: TrainConfig, n_steps: int | None = None):
    """``(state, data, key) -> (state, mean metrics)`` of ``n_steps`` (``log_every``) updates;
    the input state's buffers are donated.

    With ``config.scan_chunks`` the chunk is one jitted ``train_chunk`` (``lax.scan``); without
    (the default) a Python loop calls one jitted update per step with the same keys
    (``split(key, n)``), so both give the same updates. The loop exists because XLA:CPU ran the
    update 6.7x slower inside the scan's while loop than as its own program (0.43 s vs 2.9 s per
    update, cpu preset, 2 cores; docs/design-notes.md "cpu preset")."""
    n = config.log_every if n_steps is None else n_steps
    if config.scan_chunks:
        return jax.jit(functools.partial(train_chunk, nets, config.bc, config.batch_size, n),
                       donate_argnums=(0,))
    one = jax.jit(functools.partial(sampled_update, nets, config.bc, config.batch_size),
                  donate_argnums=(0,))

    def chunk(state, data, key):
        ms = []
        for k in jax.random.split(key, n):
            state, m = one(state, data, k)
            ms.append(m)
        return state, jax.tree_util.tree_map(lambda *v: jnp.mean(jnp.stack(v)), *ms)

    return chunk


# -- data -------------------------------------------------------------------------------------------

def transitions_from_dataset(dataset, n_demos: int | None = None) -> dict:
    """NumPy transitions of the first ``n_demos`` episodes of a ``demos.DemoDataset``.

    Raises ValueError if the dataset has fewer episodes, or lacks a field.
    """
    n_ep = len(dataset)
    if n_demos is not None and n_ep < n_demos:
        raise ValueError(f"the dataset has {n_ep} episodes; {n_demos} demos were asked for")
    tr = dataset.transitions()
    missing = [k for k in TRANSITION_KEYS + ("episode",) if k not in tr]
    if missing:
        raise ValueError(f"dataset transitions lack fields {missing}")
    keep = np.ones(len(tr["p0"]), bool) if n_demos is None else np.asarray(tr["episode"]) < n_demos
    if not keep.any():
        raise ValueError("no transitions in the selected demo episodes")
    return {k: np.asarray(tr[k])[keep] for k in TRANSITION_KEYS}


def check_transitions(data: Mapping[str, Any], config: TransporterConfig) -> None:
    """Shapes, dtypes and label ranges of transitions against the network config."""
    h, w = config.image_shape
    n = len(data["p0"])
    want = {"rgb": (n, h, w, 3), "height": (n, h, w), "p0": (n, 2), "p1": (n, 2), "rot": (n,)}
    for k, shape in want.items():
        if tuple(np.shape(data[k])) != shape:
            raise ValueError(f"transitions[{k!r}] has shape {np.shape(data[k])}, expected {shape}")
    if np.asarray(data["rgb"]).dtype != np.uint8:
        raise ValueError(f"transitions['rgb'] must be uint8, got {np.asarray(data['rgb']).dtype}")
    for k in ("p0", "p1"):
        p = np.asarray(data[k])
        if ((p < 0) | (p >= np.array([h, w]))).any():
            raise ValueError(f"transitions[{k!r}] has pixels outside {h}x{w}")
    r = np.asarray(data["rot"])
    if ((r < 0) | (r >= config.place_rotations)).any():
        raise ValueError(f"transitions['rot'] must lie in [0, {config.place_rotations})")


def device_data(data: Mapping[str, Any]) -> dict:
    """Transitions on the default device, keeping uint8 colour and float16 height."""
    return {k: jnp.asarray(data[k]) for k in TRANSITION_KEYS}


# -- the policy ---------------------------------------------------------------------------------

def greedy_actions(pick: PickNet, place: PlaceNet, pick_variables, place_variables,
                   rgb: jax.Array, height: jax.Array):
    """Greedy pick&place of a batch of observations, with the option's confidence.

    Args:
      rgb: uint8 [B, H, W, 3]; height: float [B, H, W] metres.
    Returns:
      (p0 [B, 2] int32, p1 [B, 2] int32, rot [B] int32 of ``place_rotations``, confidence [B]
      float32): confidence is the largest softmax probability of the pick attention over all
      pixels (in (0, 1]), the option's value in the implicit-greedy selection of the "HCLM w/o
      hierarchical policy" ablation (``HRLConfig.high_level``). Ours: the paper does not say
      which BC output it compared with the push Q values. Callers that drop it pay nothing
      (XLA removes the unused softmax).
    """
    x = workspace.network_input(rgb, height)
    pick_logits = pick.apply(pick_variables, x)
    p0, _ = jax.vmap(bc.argmax_action)(pick_logits)
    p1, rot = jax.vmap(bc.argmax_action)(place.apply(place_variables, x, p0))
    flat = pick_logits.reshape(pick_logits.shape[0], -1).astype(jnp.float32)
    confidence = jnp.max(jax.nn.softmax(flat, axis=-1), axis=-1)
    return p0, p1, rot, confidence


class TransporterAgent:
    """Greedy BC policy of a pick and a place net (Transporter or two-stream).

    ``act(rgb, height)`` takes one observation ([H, W, 3], [H, W]) or a batch ([B, ...]) and
    returns an ``env.Action`` (pick&place) of the same batch shape; ``policy(key, state)`` reads
    ``state.obs`` of an ``EnvState`` (batched or not) and returns (Action, valid = all True): the
    rollout policy signature.
    """

    def __init__(self, config: TransporterConfig, pick_variables, place_variables):
        self.config = config
        self.pick_variables, self.place_variables = pick_variables, place_variables
        self._act = jax.jit(functools.partial(greedy_actions, PickNet(config), PlaceNet(config)))

    @classmethod
    def from_state(cls, config: TransporterConfig, state: TrainState) -> "TransporterAgent":
        return cls(config, _variables(state.pick), _variables(state.place))

    def act(self, rgb, height):
        return self._act_and_value(rgb, height)[0]

    def _act_and_value(self, rgb, height):
        """(``env.Action``, confidence [] or [B] float32) of one observation or a batch."""
        from hclm_jax.env.env import PICK_PLACE, Action

        single = jnp.ndim(rgb) == 3
        rgb, height = (rgb[None], height[None]) if single else (rgb, height)
        p0, p1, rot, confidence = self._act(self.pick_variables, self.place_variables, rgb, height)
        prim = jnp.full(rot.shape, PICK_PLACE, jnp.int32)
        action = Action(primitive=prim, p0=p0, p1=p1, rot=rot)
        if single:
            action, confidence = jax.tree_util.tree_map(lambda a: a[0], (action, confidence))
        return action, confidence

    def policy(self, key, state):
        del key  # greedy
        action = self.act(state.obs.rgb, state.obs.height)
        return action, jnp.ones(jnp.shape(action.rot), bool)

    __call__ = policy

    def valued_policy(self, key, state):
        """``policy`` with the option's value: (Action, valid, confidence [] or [B] float32),
        the confidence of ``greedy_actions`` from the same network pass."""
        del key  # greedy
        action, confidence = self._act_and_value(state.obs.rgb, state.obs.height)
        return action, jnp.ones(jnp.shape(action.rot), bool), confidence

    @property
    def variables(self) -> tuple:
        """(pick variables, place variables): the ``params`` of ``params_policy(config)``."""
        return self.pick_variables, self.place_variables


@functools.lru_cache(maxsize=8)
def params_policy(config: TransporterConfig) -> Callable:
    """``policy(variables, key, state) -> (Action, valid)`` for one world, with the weights an
    argument (``rollout.run_episodes(..., params=agent.variables)``): one compiled program per
    network config, reused by every validation of a run instead of one compile per checkpoint."""
    from hclm_jax.env.env import PICK_PLACE, Action

    pick, place = PickNet(config), PlaceNet(config)

    def policy(variables, key, state):
        del key  # greedy
        p0, p1, rot, _ = greedy_actions(pick, place, variables[0], variables[1],
                                        state.obs.rgb[None], state.obs.height[None])
        action = Action(primitive=jnp.int32(PICK_PLACE), p0=p0[0], p1=p1[0], rot=rot[0])
        return action, jnp.ones((), bool)

    return policy


# -- validation / test ------------------------------------------------------------------------

Evaluator = Callable[[TransporterAgent, np.ndarray], dict]


def make_env_evaluator(task_name: str, batch_size: int, progress: bool = False) -> Evaluator:
    """``evaluate(agent, seeds) -> {"success_rate", "mean_length", "episodes", "env_steps_per_s"}``:
    greedy episodes of ``task_name``, ``batch_size`` at a time (``rollout.run_episodes``). The
    env is built once and reused by every call (its step compiles once), and the agent's weights
    are an argument of the compiled policy (``params_policy``), so new weights of the same
    networks do not recompile."""
    from hclm_jax.env import tasks
    from hclm_jax.env.env import Env
    from hclm_jax.training import rollout

    env = Env(tasks.make(task_name))

    def evaluate(agent: TransporterAgent, seeds) -> dict:
        out = rollout.run_episodes(env, params_policy(agent.config), np.asarray(seeds), batch_size,
                                   progress_bar=progress, params=agent.variables)
        return summarize_episodes(out.success, out.length,
                                  {"env_steps_per_s": out.env_steps / max(out.wall_s, 1e-9)})

    return evaluate


def summarize_episodes(success, length, extra: Mapping[str, Any] | None = None) -> dict:
    """{"success_rate", "mean_length", "episodes", ...extra} of per-episode outcomes."""
    success = np.asarray(success, np.float64)
    length = np.asarray(length, np.float64)
    out = {"success_rate": float(success.mean()) if success.size else float("nan"),
           "mean_length": float(length.mean()) if length.size else float("nan"),
           "episodes": int(success.size)}
    out.update(extra or {})
    return out


# -- the loop ---------------------------------------------------------------------------------------

@dataclasses.dataclass
class TrainResult:
    state: TrainState
    best_step: int | None
    checkpoint_dir: Path
    wall_time: float
    resumed_from: int | None
    steps_done: int = 0
    stopped_by_time_budget: bool = False


def make_train(config: TrainConfig, data: Mapping[str, Any], run_dir: str | os.PathLike,
               evaluate_fn: Evaluator | None = None, resume: bool = False,
               init_fn: Callable | None = None, validation_seeds=None,
               progress: bool = True) -> Callable[[jax.Array], TrainResult]:
    """``train(key)`` of a BC run writing ``run_dir/{metrics.jsonl, checkpoints/}``.

    Args:
      config: run settings.
      data: transitions (NumPy or JAX) rgb, height, p0, p1, rot (``transitions_from_dataset``).
      run_dir: run directory.
      evaluate_fn: ``evaluate(agent, seeds) -> {"success_rate", ...}`` for validation (None:
        no validation; each checkpoint is then ranked by nothing and the latest is the best).
      resume: continue from the latest checkpoint of ``run_dir`` (same ``checkpoint_config``);
        without it an existing checkpoint is an error (nothing is overwritten).
      init_fn: network initialiser (``init_train_state``).
      validation_seeds: default ``seeds.validation_seeds(config.eval_episodes)``.
    """
    from hclm_jax.training import seeds as seeds_lib

    check_transitions(data, config.network)
    run_dir = Path(run_dir)
    nets = make_networks(config.network, config.bc.learning_rate)
    chunk = make_chunk_fn(nets, config)
    val_seeds = (seeds_lib.validation_seeds(config.eval_episodes) if validation_seeds is None
                 else np.asarray(validation_seeds))

    def train(key: jax.Array) -> TrainResult:
        k_init, k_train = jax.random.split(key)
        ckpt = checkpoints.CheckpointManager(run_dir / "checkpoints", config.checkpoint_config(),
                                             metric=BEST_METRIC)
        latest = ckpt.latest_step()
        resumed_from = None
        if latest is not None and not resume:
            raise checkpoints.CheckpointError(
                f"{ckpt.root} already holds checkpoints (latest step {latest}); pass resume=True "
                "(--resume) to continue, or choose another run directory")
        if latest is not None:
            state, _ = ckpt.restore(abstract_train_state(nets), "latest")
            resumed_from = int(state.step)
        else:
            state = init_train_state(nets, k_init, init_fn=init_fn)
        writer = metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir))
        dev_data = device_data(data)
        step = int(state.step)
        bar = metrics_lib.progress_bar(config.steps, step, f"BC {config.method}", progress)
        t_start = time.perf_counter()
        out_of_time = False
        say = metrics_lib.status
        say(f"BC {config.method} on {config.task}: {len(data['p0'])} transitions, updates "
            f"{step}..{config.steps} at batch {config.batch_size}; compiling the update "
            f"({config.log_every} per chunk)")
        while step < config.steps:
            t0 = time.perf_counter()
            state, m = chunk(state, dev_data, jax.random.fold_in(k_train, step))
            m = jax.device_get(m)
            dt = time.perf_counter() - t0
            step += config.log_every
            say(f"BC step {step}/{config.steps}: loss pick {m['loss_pick']:.3f} place "
                f"{m['loss_place']:.3f}, acc pick {m['acc_pick']:.2f} place {m['acc_place']:.2f} "
                f"({config.log_every / dt:.2f} updates/s)")
            bar.update(config.log_every)
            record = metrics_lib.flatten("train", m)
            record["train/steps_per_s"] = config.log_every / dt
            record["train/samples_per_s"] = config.log_every * config.batch_size / dt
            bar.set_postfix(loss_pick=f"{m['loss_pick']:.3f}", loss_place=f"{m['loss_place']:.3f}")
            out_of_time = (config.time_budget_s > 0
                           and time.perf_counter() - t_start > config.time_budget_s)
            if step % config.eval_every == 0 or step >= config.steps or out_of_time:
                if evaluate_fn is not None and config.eval_episodes > 0:
                    t1 = time.perf_counter()
                    say(f"BC step {step}: validating on {len(val_seeds)} episodes")
                    ev = evaluate_fn(TransporterAgent.from_state(config.network, state), val_seeds)
                    record.update(metrics_lib.flatten("eval", ev))
                    record["eval/wall_s"] = time.perf_counter() - t1
                    say(f"BC step {step}: validation success {ev['success_rate']:.2f}, mean "
                        f"length {ev['mean_length']:.2f} ({record['eval/wall_s']:.0f} s)")
                ckpt.save(step, state, {k: v for k, v in record.items() if k.startswith("eval/")})
            writer.write(step, record)
            if "eval/success_rate" in record:
                curves.write_learning_curve(run_dir, f"BC {config.method} on {config.task} "
                                                     f"({config.preset} preset)")
            if out_of_time:
                break
        bar.close()
        return TrainResult(state=state, best_step=ckpt.best_step(), checkpoint_dir=ckpt.root,
                           wall_time=writer.wall_time(), resumed_from=resumed_from,
                           steps_done=step, stopped_by_time_budget=out_of_time)

    return train


# -- restoring a policy -------------------------------------------------------------------------

def load_agent(checkpoint: str | os.PathLike, step: int | str = "best"
               ) -> tuple[TransporterAgent, TrainConfig, int]:
    """(agent, config, step) from a checkpoint directory, run directory or step directory
    (a step directory selects that step). Raises ``checkpoints.CheckpointError``."""
    path = Path(checkpoint)
    root = checkpoints.checkpoint_root(path)
    if path.name.startswith(checkpoints.STEP_PREFIX):
        try:
            step = int(path.name[len(checkpoints.STEP_PREFIX):])
        except ValueError:
            raise checkpoints.CheckpointError(f"bad step directory name {path}") from None
    config = config_from_checkpoint(root)
    ckpt = checkpoints.CheckpointManager(root, None, metric=BEST_METRIC)
    nets = make_networks(config.network, config.bc.learning_rate)
    state, meta = ckpt.restore(abstract_train_state(nets), step)
    return TransporterAgent.from_state(config.network, state), config, int(meta["step"])


# -- the experiment -------------------------------------------------------------------------------

def default_dataset_path(data_dir: str | os.PathLike, task: str, n_demos: int) -> Path:
    return Path(data_dir) / f"{task}-{n_demos}"


def load_or_collect_demos(config: TrainConfig, dataset_path: Path, batch_size: int = 16,
                          progress: bool = True):
    """Open the demo dataset at ``dataset_path``, first collecting ``config.n_demos`` oracle
    demos of ``config.task`` there (``demos.collect_demos`` on train seeds, ``batch_size`` envs
    at a time) if it does not exist. Raises ``demos.DatasetError`` if collection falls short."""
    from hclm_jax.env import tasks
    from hclm_jax.env.env import Env
    from hclm_jax.training import demos

    dataset_path = Path(dataset_path)
    if not dataset_path.exists():
        metrics_lib.status(f"collecting {config.n_demos} oracle demos of {config.task} into "
                           f"{dataset_path} (compiling the env first)")
        task_config = tasks.default_config(config.task)
        env = Env(tasks.make(config.task, task_config))
        res = demos.collect_demos(env, config.n_demos, min(batch_size, config.n_demos),
                                  progress_bar=progress)
        if not res.complete:
            raise demos.DatasetError(
                f"only {len(res.episodes)} of {config.n_demos} oracle demos of {config.task} "
                f"succeeded in {res.attempts} attempts; nothing written to {dataset_path}")
        demos.write_dataset(dataset_path, config.task, task_config, res.episodes)
    return demos.open_dataset(dataset_path, expect_task=config.task)


def summary_sentence(config: TrainConfig, test: dict, untrained: dict | None,
                     steps_done: int) -> str:
    """One plain sentence on what a BC run achieved on its test episodes (and, if measured,
    what the untrained networks did on the same episodes)."""
    n = test["episodes"]
    text = (f"The {config.method} trained by BC for {steps_done} updates on {config.n_demos} "
            f"demos solved {round(test['success_rate'] * n)} of {n} {config.task} test episodes "
            f"(mean length {test['mean_length']:.2f})")
    if untrained is not None:
        text += (f"; with its untrained initial weights the same network solved "
                 f"{round(untrained['success_rate'] * n)} of the same {n}")
    return text + "."


def run_experiment(config: TrainConfig, run_dir: str | os.PathLike, dataset_path: str | os.PathLike,
                   resume: bool = False, progress: bool = True,
                   evaluator_factory: Callable[[str, int], Evaluator] = make_env_evaluator,
                   test_seeds=None, demo_batch_size: int = 16) -> dict:
    """Demos (collected if missing) -> BC -> test of the best checkpoint -> ``results.json``.

    Returns the results dict: test success rate and mean episode length, seeds, config, device,
    wall time, best step, whether CLIP weights were used.
    """
    from hclm_jax import runtime
    from hclm_jax.training import seeds as seeds_lib

    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    results_path = run_dir / "results.json"
    if results_path.exists() and not resume:
        raise FileExistsError(f"{results_path} exists; choose another run directory or --resume")
    dataset = load_or_collect_demos(config, Path(dataset_path), demo_batch_size, progress)
    data = transitions_from_dataset(dataset, config.n_demos)
    run_dir.mkdir(parents=True, exist_ok=True)  # after the data: a bad dataset leaves no run dir
    evaluate = evaluator_factory(config.task, config.rollout_batch_size)
    train = make_train(config, data, run_dir, evaluate_fn=evaluate, resume=resume,
                       progress=progress)
    result = train(jax.random.PRNGKey(config.seed))
    agent, _, best_step = load_agent(result.checkpoint_dir, "best")
    test = (seeds_lib.test_seeds(config.test_episodes) if test_seeds is None
            else np.asarray(test_seeds))
    t1 = time.perf_counter()
    metrics_lib.status(f"testing the best checkpoint (step {best_step}) on {len(test)} test "
                       "episodes")
    test_out = evaluate(agent, test) if len(test) else summarize_episodes([], [])
    test_wall = time.perf_counter() - t1
    metrics_lib.status(f"test: success {test_out['success_rate']:.2f}, mean length "
                       f"{test_out['mean_length']:.2f} over {test_out['episodes']} episodes "
                       f"({test_wall:.0f} s)")
    record = {**metrics_lib.flatten("test", test_out), "test/wall_s": test_wall}
    untrained = None
    if config.compare_untrained and len(test):
        metrics_lib.status(f"running the untrained networks on the same {len(test)} test episodes")
        nets = make_networks(config.network, config.bc.learning_rate)
        k_init, _ = jax.random.split(jax.random.PRNGKey(config.seed))  # ``make_train``'s init key
        untrained = evaluate(TransporterAgent.from_state(config.network,
                                                         init_train_state(nets, k_init)), test)
        record.update(metrics_lib.flatten("test_untrained", untrained))
    metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir)).write(
        result.steps_done, record)
    curves.write_learning_curve(run_dir, f"BC {config.method} on {config.task} "
                                         f"({config.preset} preset)")
    ts = config.network.two_stream
    results = {
        "task": config.task, "method": config.method, "preset": config.preset,
        "scale": presets.scale_of(config.preset),
        "test_success_rate": test_out["success_rate"], "test_mean_episode_length": test_out["mean_length"],
        "test_episodes": test_out["episodes"], "test_seeds": [int(s) for s in test],
        "best_step": best_step, "steps": config.steps, "steps_done": result.steps_done,
        "stopped_by_time_budget": result.stopped_by_time_budget, "batch_size": config.batch_size,
        "n_demos": config.n_demos, "n_transitions": int(len(data["p0"])),
        "dataset": str(dataset_path),
        "clip_weights_used": bool(config.method == "two-stream" and ts.use_clip),
        "clip_weights": ts.clip_weights if config.method == "two-stream" and ts.use_clip else None,
        "device": runtime.device_description(),
        **metrics_lib.timing_fields(time.perf_counter() - t0, metrics_lib.last_wall_time(run_dir),
                                    result.wall_time),
        "resumed_from_step": result.resumed_from,
        "config": checkpoints.to_jsonable(config),
    }
    results["summary"] = summary_sentence(config, test_out, untrained, result.steps_done)
    if untrained is not None:
        results["untrained_test_success_rate"] = untrained["success_rate"]
        results["untrained_test_mean_episode_length"] = untrained["mean_length"]
    if config.method == "two-stream" and not ts.use_clip:
        results["note"] = ("no CLIP weights given: the RGB stream is the lighter encoder trained "
                           "from scratch (TwoStreamConfig.use_clip=False), not CLIP RN50")
    checkpoints.write_json(results_path, results)
    return results
