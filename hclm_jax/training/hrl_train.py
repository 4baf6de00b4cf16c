"""HCLM's hierarchical training loop (issue 5 items 4-6; paper sections IV-D to IV-F, V-B; DESIGN 8).

``run_hclm(task_name, config, run_dir, pick_place_policy=None, resume=False)`` trains DLAN (high
level + push option) on batched cluttered envs with the pick&place option frozen, validates after
each epoch, keeps the best checkpoint by validation success, tests it and writes ``results.json``.

One batched env step (``HCLMConfig.num_envs`` worlds, all always running: done worlds are reset)
----------------------------------------------------------------------------------------------
1. ``policy_step`` (jitted): DLAN's ``hrl.act`` on the observation seen by DLAN (the heightmap
   sampled every ``obs_stride`` pixels, ``dlan_view``) chooses push or pick&place (epsilon
   ``high_level_epsilon_train`` = 1 in training, the paper's) and a push (argmax, or random with
   the push epsilon, marked ``is_random`` for TSUS). The push becomes ``Action(PUSH, p0, rot=k)``
   with p0 = ``dlan.map_to_image_pixel`` scaled back to the heightmap (``dlan_to_env_pixel``) and
   rot = bin k of 12. Pick&place runs the frozen option ``pick_place_policy(key, state) ->
   (Action, valid)`` (vmapped). **Ours:** when the option refuses (``valid`` False, e.g. the oracle
   sees no target) the env executes the push instead and the transition is stored as a push.
2. The env step (``BatchedEnv``'s jitted step); the STP reward is the env's ``state.reward``
   (weights ``HRLConfig.push_reward_weight`` / ``pick_place_reward_weight`` passed to the env).
3. ``store_and_update`` (two jitted programs, ``store`` and ``sampled_update``, the loop between
   them in Python): the ``num_envs`` transitions go into the prioritized replay
   (o_tm1 and o_t as uint8 RGB + float16 height at DLAN's resolution, a_high, push k/u/v in the
   push-map frame, is_random, reward, terminal); transitions of physics-failed worlds get
   priority 0 (never sampled). Then ``updates_per_step * num_envs`` updates (``hrl.update_step``
   on replay samples with importance weights; new priorities written back), once the replay
   holds ``replay.min_size`` transitions.
4. Worlds that are done are reset (``reset_where``) with the next unused train seeds.

The terminal flag of a transition is success, task failure or physics failure, not the
episode's step limit (a time limit is not a terminal state; bootstrapping is gated by eta anyway).

Python runs once per batched env step (host reads of done flags, then reset of done worlds),
not only at epoch boundaries as STYLE prefers: auto-reset inside one ``lax.scan`` would run the
reset (whose clutter settling costs about a primitive) for every world at every step under
``vmap``, and would compile the MJX step a second time beside the one evaluation uses. Every
piece is jitted once: one env step, one reset, one policy (epsilons are arguments; training and
evaluation share it), one store-and-update; validation and test run the same ``num_envs`` batch.

Epochs, seeds, checkpoints, resume
----------------------------------
- An epoch ends when ``episodes_per_epoch`` training episodes have ended; worlds in mid-episode
  carry over into the next epoch. Episode i (over the whole run) is drawn from train seed
  ``seeds.train_seeds(1, i)`` (``rollout.episode_keys``); the policy key of env step t is
  ``fold_in(run_key, t)``.
- After each epoch: greedy validation (both epsilons 0) on ``validation_episodes`` validation
  seeds; metrics (flat dict, ``train/...``, ``eval/...``) to ``RUN_DIR/metrics.jsonl``; an orbax
  checkpoint ``RUN_DIR/checkpoints/step_<epoch>`` of {DLAN train state, epoch, run key, episodes
  started, env steps, updates} (``checkpoints.CheckpointManager``: the latest and the best by
  ``eval/success_rate`` are kept).
- ``resume=True`` restores the latest checkpoint and continues with the next epoch, so a killed
  run loses at most the epoch in progress. The replay buffer is NOT checkpointed (it would be
  GBs): a resumed run starts with an empty replay (no updates until it holds ``min_size``
  transitions again), and its worlds start fresh episodes (on unused train seeds).
- At the end the best checkpoint is tested on ``test_episodes`` test seeds and
  ``RUN_DIR/results.json`` written.

Ours: DLAN may see the heightmap subsampled by ``obs_stride`` (the ``small`` preset uses 4, i.e.
80 x 40 pixels, so that 12 rotated DLAN passes fit a 2-core CPU); a DLAN pixel (r, c) is the
heightmap pixel (r s + s // 2, c s + s // 2). ``default`` uses stride 1 (the paper's resolution).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import overrides as overrides_lib, workspace
from hclm_jax.algorithms import exploration, hrl
from hclm_jax.algorithms.hrl import HRLBatch, HRLTrainConfig, HRLTrainState
from hclm_jax.algorithms.hrl_config import (HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH, TPG_CONFIG,
                                             ExplorationConfig, HRLConfig, ReplayConfig,
                                             SEQConfig)
from hclm_jax.algorithms.replay import PrioritizedBuffer, make_prioritized_buffer
from hclm_jax.env.env import PICK_PLACE, PUSH, Action, BatchedEnv, Env, EnvConfig, EnvState
from hclm_jax.env.task import Task
from hclm_jax.networks import dlan as dlan_lib
from hclm_jax.networks.dlan import DLANConfig
from hclm_jax.networks.two_stream import TwoStreamConfig
from hclm_jax.training import checkpoints, curves, metrics as metrics_lib, presets
from hclm_jax.training import seeds as seeds_lib
from hclm_jax.training.presets import PRESETS

Array = jax.Array
log = logging.getLogger(__name__)
PickPlacePolicy = Callable[[Array, EnvState], tuple[Action, Array]]
# (key, one world) -> (Action, valid, value [] float): an option that also rates its action
ValuedPickPlacePolicy = Callable[[Array, EnvState], tuple[Action, Array, Array]]

# ``cpu`` preset sizes (docs/design-notes.md "cpu preset"): DLAN's view stride, epochs, episodes.
CPU_OBS_STRIDE = 4
CPU_EPOCHS = 6
CPU_EPISODES_PER_EPOCH = 20
CPU_LEARNING_RATE = 1e-3  # DLAN's Adam step size at the ``cpu`` preset (preset_config)
BEST_METRIC = "eval/success_rate"
RESULTS_FILE = "results.json"
ORACLE = "oracle"  # ``pick_place_policy="oracle"``: the task's scripted oracle as the option


# -- config ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class HCLMConfig:
    """Settings of an HCLM run (frozen, typed; bad values raise ``ValueError``).

    Algorithm constants (gamma, tau, epsilons, SEQ, replay size and batch, learning rate, epochs,
    episodes per epoch, validation/test episodes, updates per step, target period, STP weights)
    live in ``train.hrl`` (``hrl_config.HRLConfig``, documented there); the network in
    ``train.dlan``.

    Attributes:
      train: DLAN architecture + HRL constants (``hrl.HRLTrainConfig``).
      num_envs: worlds stepped at once in training, validation and test (one compiled batch).
        Ours: 64 in ``default`` (one GPU), 2 in ``small``.
      obs_stride: DLAN sees every ``obs_stride``-th heightmap pixel (``dlan_view``); must divide
        320 and 160, and ``train.dlan.image_shape`` must be (320 / s, 160 / s). Ours: 1 in
        ``default`` (paper resolution), 4 in ``small``.
      pick_place_checkpoint: BC checkpoint (run, checkpoint or step directory of
        ``python -m experiments.train --task <clean task> --method two-stream``) of the frozen
        pick&place option, used when ``run_hclm`` gets no ``pick_place_policy``.
      seed: seed of DLAN's init, exploration and replay sampling (episode seeds come from
        ``seeds.train_seeds`` and do not depend on it).
      progress: tqdm bars on stderr.
      time_budget_s: wall-clock seconds of this session (compilation included) after which no
        further training epoch starts; the epoch in progress is validated and checkpointed, then
        the best checkpoint is tested as usual. 0 (default) = train all ``epochs``. Ours, for
        fixed-length GPU sessions; ``results.json`` says whether it cut the run short.
      preset: name of the preset the settings started from (``preset_config``; "custom"
        otherwise): a label for results.json and the report.
      compare_pick_place_only: after the test, also run the frozen pick&place option alone
        (the Pick&Place-only baseline, paper Table II) on the same test episodes; results.json
        gets ``pick_place_only_*`` and the summary sentence compares the two. Ours; on in the
        ``cpu`` preset.
    """

    train: HRLTrainConfig = dataclasses.field(default_factory=HRLTrainConfig)
    num_envs: int = 64
    obs_stride: int = 1
    pick_place_checkpoint: str | None = None
    seed: int = 0
    progress: bool = True
    time_budget_s: float = 0.0
    preset: str = "custom"
    compare_pick_place_only: bool = False

    def __post_init__(self):
        if not isinstance(self.preset, str):
            raise ValueError(f"HCLMConfig.preset must be a string, got {self.preset!r}")
        if not isinstance(self.compare_pick_place_only, bool):
            raise ValueError(f"HCLMConfig.compare_pick_place_only must be a bool, got "
                             f"{self.compare_pick_place_only!r}")
        if not isinstance(self.train, HRLTrainConfig):
            raise ValueError(f"HCLMConfig.train must be an HRLTrainConfig, got {self.train!r}")
        for name in ("num_envs", "obs_stride"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"HCLMConfig.{name} must be a positive int, got {v!r}")
        if not isinstance(self.time_budget_s, (int, float)) or self.time_budget_s < 0:
            raise ValueError(f"HCLMConfig.time_budget_s must be a number >= 0, got "
                             f"{self.time_budget_s!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"HCLMConfig.seed must be an int >= 0, got {self.seed!r}")
        h, w = workspace.IMAGE_SHAPE
        s = self.obs_stride
        if h % s or w % s:
            raise ValueError(f"HCLMConfig.obs_stride={s} must divide the {h}x{w} heightmap")
        if tuple(self.train.dlan.image_shape) != (h // s, w // s):
            raise ValueError(f"train.dlan.image_shape must be {(h // s, w // s)} for obs_stride={s}, "
                             f"got {tuple(self.train.dlan.image_shape)}")
        if self.train.dlan.n_rotations != workspace.PUSH_ROTATIONS:
            raise ValueError(f"train.dlan.n_rotations must be the env's {workspace.PUSH_ROTATIONS} "
                             f"push bins, got {self.train.dlan.n_rotations}")
        if self.pick_place_checkpoint is not None and not isinstance(self.pick_place_checkpoint, str):
            raise ValueError("HCLMConfig.pick_place_checkpoint must be a path string or None")

    @property
    def hrl(self) -> HRLConfig:
        return self.train.hrl

    def checkpoint_config(self) -> dict:
        """What a checkpoint must agree with to be resumed: everything but the budget (epochs,
        validation/test episodes), the option's path and the progress bars."""
        d = checkpoints.to_jsonable(self)
        for k in ("epochs", "validation_episodes", "test_episodes"):
            d["train"]["hrl"].pop(k)
        d.pop("pick_place_checkpoint")
        d.pop("progress")
        d.pop("time_budget_s")
        d.pop("preset")
        d.pop("compare_pick_place_only")
        return d


def preset_config(preset: str = "default", pick_place_checkpoint: str | None = None,
                  clip_weights: str | None = None, **overrides) -> HCLMConfig:
    """``HCLMConfig`` of a preset, with top-level field overrides (None values are ignored).

    - ``default`` (one GPU): DLAN at full resolution with the published widths (CLIP RN50 if
      ``clip_weights`` is given, else the lighter RGB encoder), 64 envs, HRLConfig's defaults
      (20 epochs x 100 episodes, 100 validation and 100 test episodes, replay 10k, batch 8).
    - ``small`` (2-core CPU smoke run, minutes): DLAN on the heightmap subsampled by 4 (80 x 40),
      widths 4 (high level 8), 2 envs, 2 epochs x 2 episodes, 2 validation and 2 test episodes,
      replay 64, batch 2, updates from 2 transitions on, tau 1, target period 10.
    - ``cpu`` (a real run on a 2-core CPU, under an hour with validation and a 100-episode
      test; sizes measured in docs/design-notes.md "cpu preset"): DLAN on the heightmap
      subsampled by ``CPU_OBS_STRIDE`` (80 x 40, 12.5 mm pixels) with widths 16 (high level 64),
      one world, ``CPU_EPOCHS`` epochs x ``CPU_EPISODES_PER_EPOCH`` episodes, 10 validation
      episodes per epoch, 100 test episodes, replay 2000, batch 4 from 8 transitions on, Adam
      lr ``CPU_LEARNING_RATE`` (1e-3) and 2 updates per env step (lr 1e-4 and 1 update per
      step validated at 0 % in every epoch: the high level never learned to pick; session 6's
      run with these values validated at 60 % after epoch 3), TSUS tau = 1 epoch (5 of the 6
      epochs in stage two), push epsilon annealed over 3 epochs, target period 50 updates; SEQ's
      pixel constants scaled to the coarser pixels (k_x 2, k_y 1, sigma 1 / 0.5: the same 2.5 cm
      by 1 cm region as the paper-scale 8 / 3 at 3.125 mm).
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    use_clip = clip_weights is not None
    h, w = workspace.IMAGE_SHAPE
    overrides = {"preset": preset, **overrides}
    if preset == "cpu":
        stride, width = CPU_OBS_STRIDE, 16
        dl = DLANConfig(two_stream=TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights,
                                                   rgb_width=width, decoder_width=width,
                                                   depth_width=width),
                        image_shape=(h // stride, w // stride), high_width=4 * width,
                        high_hidden=4 * width)
        hc = HRLConfig(tau=1, learning_rate=CPU_LEARNING_RATE, updates_per_step=2,
                       epochs=CPU_EPOCHS, episodes_per_epoch=CPU_EPISODES_PER_EPOCH,
                       validation_episodes=10, test_episodes=100, target_update_period=50,
                       seq=SEQConfig(sigma_x=1.0, sigma_y=0.5, k_x=2, k_y=1),
                       exploration=ExplorationConfig(push_epsilon_decay_epochs=3.0),
                       replay=ReplayConfig(buffer_size=2000, batch_size=4, min_size=8))
        base = HCLMConfig(train=HRLTrainConfig(dlan=dl, hrl=hc), num_envs=1, obs_stride=stride,
                          pick_place_checkpoint=pick_place_checkpoint, compare_pick_place_only=True)
    elif preset == "small":
        stride = 4
        dl = DLANConfig(two_stream=TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights,
                                                   rgb_width=4, decoder_width=4, depth_width=4),
                        image_shape=(h // stride, w // stride), high_width=8, high_hidden=8)
        hc = HRLConfig(tau=1, epochs=2, episodes_per_epoch=2, validation_episodes=2,
                       test_episodes=2, target_update_period=10,
                       exploration=ExplorationConfig(push_epsilon_decay_epochs=2.0),
                       replay=ReplayConfig(buffer_size=64, batch_size=2, min_size=2))
        base = HCLMConfig(train=HRLTrainConfig(dlan=dl, hrl=hc), num_envs=2, obs_stride=stride,
                          pick_place_checkpoint=pick_place_checkpoint)
    else:  # bfloat16 compute on a GPU (presets.compute_dtype: mixed precision, issue 12)
        dl = DLANConfig(two_stream=TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights,
                                                   dtype=presets.compute_dtype(preset)))
        base = HCLMConfig(train=HRLTrainConfig(dlan=dl, hrl=HRLConfig()), num_envs=64,
                          obs_stride=1, pick_place_checkpoint=pick_place_checkpoint)
    return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})


def with_hrl(config: HCLMConfig, **hrl_overrides) -> HCLMConfig:
    """``config`` with ``train.hrl`` fields replaced (e.g. ``epochs=3``; None values ignored)."""
    kw = {k: v for k, v in hrl_overrides.items() if v is not None}
    return dataclasses.replace(config, train=dataclasses.replace(
        config.train, hrl=dataclasses.replace(config.train.hrl, **kw)))


def config_from_checkpoint(directory) -> HCLMConfig:
    """An ``HCLMConfig`` rebuilt from a run's ``checkpoints/config.json`` (budget fields take
    their defaults)."""
    saved = dict(checkpoints.load_config(directory))
    saved.pop("task", None)  # ``run_hclm`` records the task beside the config
    return checkpoints.from_jsonable(HCLMConfig, saved)


# -- pure pieces (module level, bound with functools.partial) ----------------------------------

def dlan_view(rgb: Array, height: Array, stride: int) -> tuple[Array, Array]:
    """What DLAN sees and the replay stores: ([..., H/s, W/s, 3] uint8, [..., H/s, W/s] float16),
    pixel (r, c) = heightmap pixel (r s + s // 2, c s + s // 2)."""
    o = stride // 2
    rgb = rgb[..., o::stride, o::stride, :].astype(jnp.uint8)
    height = height[..., o::stride, o::stride].astype(jnp.float16)
    return rgb, height


def dlan_to_env_pixel(pixel: Array, stride: int) -> Array:
    """[..., 2] DLAN image pixel -> heightmap pixel (``Action.p0``), clipped into the image."""
    p = pixel * stride + stride // 2
    return jnp.clip(p, 0, jnp.array([workspace.HEIGHT - 1, workspace.WIDTH - 1])).astype(jnp.int32)


def policy_step(train_config: HRLTrainConfig, stride: int, pick_place_policy: PickPlacePolicy,
                valued_option: ValuedPickPlacePolicy | None, variables: dict, key: Array,
                state: EnvState, epsilon_high: Array, epsilon_push: Array) -> tuple[Action, dict]:
    """HCLM's decision for a batch of worlds (module docstring, step 1).

    ``train_config.hrl.high_level`` says who chooses push vs pick&place: DLAN's high level
    ("learned"), the larger of the push maps' maximum and the option's value on greedy steps
    ("implicit-greedy": ``valued_option(key, state)`` gives the action and its value from one
    network pass and stands in for ``pick_place_policy``; None: the value is 1 where the option
    acts, 0 where it refuses), or the step parity ("alternating": pick&place on even steps).

    Returns:
      (Action [B], record): ``a_high`` [B] executed high-level action, ``push_k/u/v`` [B] push in
      the push-map frame, ``is_random_push`` [B], ``fallback`` [B] (pick&place chosen but the
      option refused, so a push ran), ``rgb`` / ``height`` [B, h, w(, 3)] DLAN's view of o_tm1.
    """
    k_dlan, k_pp = jax.random.split(key)
    rgb, height = dlan_view(state.obs.rgb, state.obs.height, stride)
    x = workspace.network_input(rgb, height.astype(jnp.float32))
    a = hrl.act(variables, k_dlan, x, epsilon_high, epsilon_push, train_config)
    b = x.shape[0]
    pp_keys = jax.random.split(k_pp, b)
    want_pp = a.high.action == HIGH_LEVEL_PICK_PLACE
    mode = train_config.hrl.high_level
    if mode == "implicit-greedy" and valued_option is not None:
        pp, pp_valid, value = jax.vmap(valued_option)(pp_keys, state)
    else:
        pp, pp_valid = jax.vmap(pick_place_policy)(pp_keys, state)
        value = pp_valid
    if mode == "alternating":
        want_pp = state.steps % 2 == 0
    elif mode == "implicit-greedy":
        value = jnp.asarray(value, jnp.float32)
        want_pp = jnp.where(a.high.is_random, want_pp, value >= a.q_push_max)
    do_pp = want_pp & jnp.asarray(pp_valid, bool)
    push_p0 = dlan_to_env_pixel(a.pixel, stride)
    action = Action(
        primitive=jnp.where(do_pp, PICK_PLACE, PUSH).astype(jnp.int32),
        p0=jnp.where(do_pp[:, None], jnp.asarray(pp.p0, jnp.int32), push_p0),
        p1=jnp.where(do_pp[:, None], jnp.asarray(pp.p1, jnp.int32), 0),
        rot=jnp.where(do_pp, jnp.asarray(pp.rot, jnp.int32), a.rot).astype(jnp.int32))
    record = {
        "a_high": jnp.where(do_pp, HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH).astype(jnp.int32),
        "push_k": a.push.k, "push_u": a.push.u, "push_v": a.push.v,
        "is_random_push": a.push.is_random, "fallback": want_pp & ~do_pp,
        "rgb": rgb, "height": height,
    }
    return action, record


def transition_spec(config: HCLMConfig) -> dict:
    """One replay item (``jax.ShapeDtypeStruct``s): compact, dtype-preserving storage."""
    h, w = config.train.dlan.image_shape
    i32, f32 = jnp.int32, jnp.float32
    s = jax.ShapeDtypeStruct
    return {
        "rgb_tm1": s((h, w, 3), jnp.uint8), "height_tm1": s((h, w), jnp.float16),
        "rgb_t": s((h, w, 3), jnp.uint8), "height_t": s((h, w), jnp.float16),
        "a_high": s((), i32), "push_k": s((), i32), "push_u": s((), i32), "push_v": s((), i32),
        "is_random_push": s((), jnp.bool_), "r_t": s((), f32), "done_t": s((), jnp.bool_),
    }


def make_buffer(config: HCLMConfig) -> PrioritizedBuffer:
    r = config.hrl.replay
    if r.buffer_size < config.num_envs:
        raise ValueError(f"replay.buffer_size={r.buffer_size} must hold one batched step of "
                         f"num_envs={config.num_envs} transitions")
    return make_prioritized_buffer(r.buffer_size, r.batch_size, r.alpha, r.beta_start,
                                   transition_spec(config), min_size=r.min_size,
                                   priority_eps=r.priority_eps)


def to_batch(items: Mapping[str, Array], weights: Array) -> HRLBatch:
    """Replay items [B, ...] -> ``HRLBatch`` (network inputs as float32)."""
    return HRLBatch(
        obs_tm1=workspace.network_input(items["rgb_tm1"], items["height_tm1"].astype(jnp.float32)),
        a_high=items["a_high"], push_k=items["push_k"], push_u=items["push_u"],
        push_v=items["push_v"], is_random_push=items["is_random_push"], r_t=items["r_t"],
        done_t=items["done_t"],
        obs_t=workspace.network_input(items["rgb_t"], items["height_t"].astype(jnp.float32)),
        weights=weights)


def store(buffer: PrioritizedBuffer, replay_state, items: dict, failed: Array):
    """Add a batch of transitions to the replay, with priority 0 where ``failed`` [B] (a
    physics-failed world's transition is never sampled)."""
    n = failed.shape[0]
    slots = jnp.mod(replay_state.insert_index + jnp.arange(n, dtype=jnp.int32), buffer.max_size)
    replay_state = buffer.add(replay_state, items)
    pri = replay_state.priorities
    return replay_state.replace(priorities=pri.at[slots].set(jnp.where(failed, 0.0, pri[slots])))


def can_update(buffer: PrioritizedBuffer, replay_state) -> Array:
    """[] bool: the replay holds ``min_size`` transitions and some positive priority."""
    return buffer.can_sample(replay_state) & (jnp.sum(replay_state.priorities) > 0)


def sampled_update(train_config: HRLTrainConfig, buffer: PrioritizedBuffer,
                   train_state: HRLTrainState, replay_state, key: Array, epoch: Array,
                   beta: Array):
    """One ``hrl.update_step`` on a prioritized sample drawn with ``key``, new priorities
    written back. Returns (train_state, replay_state, metrics of ``_UPDATE_METRICS``)."""
    sample = buffer.sample(replay_state, key, beta)
    train_state, m, priorities = hrl.update_step(
        train_state, to_batch(sample.items, sample.weights), epoch, train_config)
    replay_state = buffer.update_priorities(replay_state, sample.indices, priorities)
    return train_state, replay_state, {k: m[k] for k in _UPDATE_METRICS}


def store_and_update(runtime: "_Runtime", n_updates: int, train_state: HRLTrainState,
                     replay_state, key: Array, items: dict, failed: Array, epoch: Array,
                     beta: Array):
    """``store``, then ``n_updates`` ``sampled_update`` calls (keys ``fold_in(key, i)``) if
    ``can_update``. Returns (train_state, replay_state, metric sums, updates done).

    The loop and the check run in Python around two jitted programs, not as a ``fori_loop``
    under ``lax.cond`` inside one: XLA:CPU ran the update 16x slower inside the loop (61 s vs
    3.8 s, DLAN width 16 at 80 x 40, batch 4; docs/design-notes.md "cpu preset")."""
    replay_state = runtime.store(replay_state, items, failed)
    sums = {k: jnp.zeros((), jnp.float32) for k in _UPDATE_METRICS}
    if not bool(runtime.can_update(replay_state)):
        return train_state, replay_state, sums, 0
    for i in range(n_updates):
        train_state, replay_state, m = runtime.update(train_state, replay_state,
                                                      jax.random.fold_in(key, i), epoch, beta)
        sums = {k: sums[k] + m[k] for k in _UPDATE_METRICS}
    return train_state, replay_state, sums, n_updates


_UPDATE_METRICS = ("train/loss", "train/loss_push", "train/loss_high", "train/grad_norm",
                   "train/push_fraction", "train/tsus_gate_mean", "train/abs_td_push",
                   "train/abs_td_high", "train/q_high_mean", "train/q_push_max")


def _strip(state: EnvState) -> EnvState:
    """The state without ``info`` (reset and step give different info keys; stripping keeps one
    pytree structure, so every jitted function compiles once)."""
    return state.replace(info={})


# -- the runtime: env + compiled pieces ----------------------------------------------------------

class _Runtime:
    """The env and the jitted pieces of a run (built once per ``run_hclm``)."""

    def __init__(self, task_name: str, config: HCLMConfig, pick_place_policy):
        from hclm_jax.env import tasks
        from hclm_jax.training import rollout

        self.config = config
        self.option_arg = pick_place_policy  # what the caller passed (cache check)
        hc = config.hrl
        env_cfg = EnvConfig(push_reward_weight=hc.push_reward_weight,
                            pick_place_reward_weight=hc.pick_place_reward_weight,
                            task_failure_reward=hc.task_failure_reward)
        task = tasks.make(task_name) if isinstance(task_name, str) else task_name
        self.env = Env(task, env_cfg)
        self.batched = BatchedEnv(self.env)
        if isinstance(pick_place_policy, str):
            if pick_place_policy != ORACLE:
                raise ValueError(f"pick_place_policy must be a callable or {ORACLE!r}, got "
                                 f"{pick_place_policy!r}")
            pick_place_policy = rollout.oracle_policy(self.env)
        self.pick_place_policy = pick_place_policy
        self.valued_option = valued_option(pick_place_policy)
        self.buffer = make_buffer(config)
        n_updates = hc.updates_per_step * config.num_envs
        train = static_train_config(config)
        self.policy = jax.jit(functools.partial(policy_step, train, config.obs_stride,
                                                pick_place_policy, self.valued_option))
        self.store = jax.jit(functools.partial(store, self.buffer), donate_argnums=(0,))
        self.can_update = jax.jit(functools.partial(can_update, self.buffer))
        self.update = jax.jit(functools.partial(sampled_update, train, self.buffer),
                              donate_argnums=(0, 1))
        self.store_and_update = functools.partial(store_and_update, self, n_updates)
        self.select = jax.jit(rollout.select_worlds)
        self.view = jax.jit(functools.partial(dlan_view, stride=config.obs_stride))

    def reset(self, keys: Array) -> EnvState:
        return _strip(self.batched.reset(keys))

    def step(self, state: EnvState, action: Action) -> tuple[EnvState, dict]:
        new = self.batched.step(state, action, check=False)
        return _strip(new), new.info


def valued_option(pick_place_policy) -> ValuedPickPlacePolicy | None:
    """The option with its value, for the implicit-greedy selection: a BC agent's
    ``valued_policy`` when the policy is ``TransporterAgent.policy`` (or an object with a
    ``valued_policy`` method), else None (the option counts 1 wherever it acts)."""
    owner = getattr(pick_place_policy, "__self__", pick_place_policy)
    return getattr(owner, "valued_policy", None)


def static_train_config(config: HCLMConfig) -> HRLTrainConfig:
    """``config.train`` with the budget fields (unused by ``act`` and ``update_step``) fixed, so
    that runs differing only in their budget share compiled programs."""
    hc = dataclasses.replace(config.hrl, epochs=1, validation_episodes=1, test_episodes=1)
    return dataclasses.replace(config.train, hrl=hc)


# One runtime per (task, compiled settings, option): a second run in the same process (a resume,
# a test) reuses the compiled env and networks. Holds at most a few entries.
_RUNTIMES: dict = {}
_MAX_RUNTIMES = 2


def _runtime_for(task, config: HCLMConfig, pick_place_policy) -> _Runtime:
    key = (task if isinstance(task, str) else id(task), static_train_config(config),
           config.num_envs, config.obs_stride,
           pick_place_policy if isinstance(pick_place_policy, str) else id(pick_place_policy))
    rt = _RUNTIMES.get(key)
    stale = rt is not None and ((not isinstance(task, str) and rt.env.task is not task)
                                or (rt.option_arg is not pick_place_policy
                                    and rt.option_arg != pick_place_policy))
    if rt is None or stale:
        if len(_RUNTIMES) >= _MAX_RUNTIMES:
            _RUNTIMES.pop(next(iter(_RUNTIMES)))
        _RUNTIMES.pop(key, None)
        rt = _RUNTIMES[key] = _Runtime(task, config, pick_place_policy)
    rt.config = config
    return rt


def _episode_keys(first: int, n: int) -> tuple[Array, np.ndarray]:
    """Reset keys of train episodes first..first+n-1 and their seeds."""
    from hclm_jax.training import rollout

    seeds = seeds_lib.train_seeds(n, first)
    reset_keys, _ = rollout.episode_keys(seeds)
    return reset_keys, seeds


# -- evaluation ------------------------------------------------------------------------------------

def evaluate(rt: _Runtime, variables: dict, seeds, key: Array | None = None) -> dict:
    """Greedy episodes (both epsilons 0 unless ``exploration`` says otherwise) on ``seeds``,
    ``num_envs`` at a time; each episode depends only on its seed.

    Returns a flat dict: success_rate, mean_episode_length, mean_reward (per executed step),
    push_count / pick_place_count / fallback_count (per episode), physics_failures, episodes,
    env_steps_per_s.
    """
    from hclm_jax.training import rollout

    cfg = rt.config
    exp = cfg.hrl.exploration
    eps_h = jnp.float32(exploration.high_level_epsilon(exp, training=False))
    eps_p = exploration.push_epsilon(jnp.float32(0), exp, training=False)
    seeds = np.asarray(seeds, np.int64).reshape(-1)
    key = jax.random.PRNGKey(0) if key is None else key
    b = cfg.num_envs
    t0 = time.perf_counter()
    out = {k: [] for k in ("success", "length", "reward", "push", "pick", "fallback", "failed")}
    env_steps = 0
    max_steps = int(rt.env.task.max_steps)
    for lo in range(0, len(seeds), b):
        chunk = seeds[lo:lo + b]
        n = len(chunk)
        batch = np.concatenate([chunk, np.full(b - n, chunk[-1], np.int64)])
        reset_keys, _ = rollout.episode_keys(batch)
        state = rt.reset(reset_keys)
        ended = np.zeros(b, bool)
        ended[n:] = True
        acc = {k: np.zeros(b) for k in ("reward", "push", "pick", "fallback", "failed")}
        for t in range(max_steps):
            ended |= np.asarray(state.done)
            if ended.all():
                break
            action, rec = rt.policy(variables, jax.random.fold_in(key, lo * max_steps + t),
                                    state, eps_h, eps_p)
            new, info = rt.step(state, action)
            active = ~ended
            acc["reward"] += np.where(active, np.nan_to_num(np.asarray(new.reward)), 0.0)
            prim = np.asarray(action.primitive)
            acc["push"] += active & (prim == PUSH)
            acc["pick"] += active & (prim == PICK_PLACE)
            acc["fallback"] += active & np.asarray(rec["fallback"])
            acc["failed"] += active & np.asarray(info["physics_failed"])
            env_steps += int(active[:n].sum())
            state = rt.select(jnp.asarray(active), new, state)
        out["success"].append(np.asarray(state.success)[:n])
        out["length"].append(np.asarray(state.steps)[:n])
        for k in ("reward", "push", "pick", "fallback", "failed"):
            out[k].append(acc[k][:n])
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
    wall = time.perf_counter() - t0
    steps = max(float(cat["length"].sum()), 1.0)
    mean = lambda a: float(np.mean(a)) if len(a) else float("nan")
    return {
        "success_rate": mean(cat["success"]), "mean_episode_length": mean(cat["length"]),
        "mean_reward": float(cat["reward"].sum() / steps), "push_count": mean(cat["push"]),
        "pick_place_count": mean(cat["pick"]), "fallback_count": mean(cat["fallback"]),
        "physics_failures": int(cat["failed"].sum()), "episodes": int(len(seeds)),
        "env_steps_per_s": env_steps / max(wall, 1e-9), "wall_s": wall,
        "success": [bool(s) for s in cat["success"]],
        "length": [int(x) for x in cat["length"]],
    }


def _eval_metrics(prefix: str, ev: dict) -> dict:
    return {f"{prefix}/{k}": v for k, v in ev.items() if k not in ("success", "length")}


# -- checkpoints ---------------------------------------------------------------------------------

def _example_obs(config: HCLMConfig) -> Array:
    return jnp.zeros((1, *config.train.dlan.image_shape, 6), jnp.float32)


def abstract_checkpoint(config: HCLMConfig) -> dict:
    """Shapes and dtypes of a checkpoint's pytree (restore target; nothing computed or loaded)."""
    x = _example_obs(config)

    def build(k):
        variables = dict(dlan_lib.make_network(config.train.dlan).init(k, x))
        return _ckpt_tree(hrl.init_train_state(k, config.train, x, variables=variables), 0,
                          jax.random.PRNGKey(0), 0, 0, 0)

    return jax.eval_shape(build, jax.random.PRNGKey(0))


def _ckpt_tree(train_state, epoch, key, episodes_started, env_steps, updates) -> dict:
    """Replay-free state of a run (what a checkpoint holds); counters are int32 scalars."""
    return {"train_state": train_state, "epoch": jnp.asarray(epoch, jnp.int32),
            "rng": jnp.asarray(key, jnp.uint32),
            "episodes_started": jnp.asarray(episodes_started, jnp.int32),
            "env_steps": jnp.asarray(env_steps, jnp.int32),
            "updates": jnp.asarray(updates, jnp.int32)}


def load_train_state(run_dir, step: int | str = "best") -> tuple[HRLTrainState, HCLMConfig, dict]:
    """(DLAN train state, config, meta) of a run directory's checkpoint ("best", "latest" or an
    epoch number). Raises ``checkpoints.CheckpointError``."""
    root = checkpoints.checkpoint_root(run_dir)
    config = config_from_checkpoint(root)
    mgr = checkpoints.CheckpointManager(root, None, metric=BEST_METRIC)
    tree, meta = mgr.restore(abstract_checkpoint(config), step)
    return tree["train_state"], config, meta


# -- the loop --------------------------------------------------------------------------------------

def _resolve_pick_place(task_name: str, config: HCLMConfig, pick_place_policy):
    """(policy or "oracle", description) of the frozen pick&place option."""
    from hclm_jax.env import tasks

    if pick_place_policy is not None:
        if isinstance(pick_place_policy, str):
            return pick_place_policy, "oracle (task's scripted oracle: the oracle-options ablation)"
        name = getattr(pick_place_policy, "__qualname__", None) or type(pick_place_policy).__name__
        return pick_place_policy, f"given callable {name}"
    clean = task_name[len(tasks.CLUTTERED_PREFIX):] if task_name.startswith(
        tasks.CLUTTERED_PREFIX) else task_name
    if config.pick_place_checkpoint is None:
        raise ValueError(
            f"HCLM needs a frozen pick&place option for {task_name!r}: pass pick_place_policy, or "
            f"set HCLMConfig.pick_place_checkpoint to a BC run of the clean task; train one with "
            f"`python -m experiments.train --task {clean} --method two-stream`")
    from hclm_jax.training import bc_policy  # the option's policy, not the BC trainer

    agent, bc_cfg, step = bc_policy.load_agent(config.pick_place_checkpoint, "best")
    if bc_cfg.task != clean:
        raise ValueError(f"pick_place_checkpoint {config.pick_place_checkpoint} was trained on "
                         f"{bc_cfg.task!r}; {task_name!r} needs one of {clean!r}")
    return agent.policy, f"bc {bc_cfg.method} {config.pick_place_checkpoint} (step {step})"


def run_hclm(task_name: str | Task, config: HCLMConfig, run_dir: str | os.PathLike,
             pick_place_policy: PickPlacePolicy | str | None = None, resume: bool = False, *,
             init_variables: dict | None = None,
             epoch_callback: Callable[[int, HRLTrainState], None] | None = None,
             validation_seeds=None, test_seeds=None) -> dict:
    """Train HCLM on ``task_name`` (a cluttered task) and test the best checkpoint.

    Args:
      task_name: ``hclm_jax.env.tasks.names()`` entry (normally ``cluttered-...``), or a
        ``Task`` object (tests).
      config: ``HCLMConfig`` (``preset_config``).
      run_dir: writes ``metrics.jsonl``, ``checkpoints/`` and ``results.json`` here.
      pick_place_policy: the frozen pick&place option ``(key, state) -> (Action, valid)`` for one
        world (e.g. ``bc_policy.TransporterAgent.policy``); ``"oracle"`` uses the task's oracle
        (an "oracle options" ablation, and the tests' option); None loads
        ``config.pick_place_checkpoint`` (a BC run of the clean task), failing with a message
        saying how to train one.
      resume: continue from the latest checkpoint of ``run_dir``; without it existing
        checkpoints or results are an error (nothing is overwritten).
      init_variables: ready DLAN variables for a fresh run (tests: a fast NumPy init).
      epoch_callback: called as ``f(epoch, train_state)`` before each training epoch (0-based).
      validation_seeds, test_seeds: default ``seeds.validation_seeds(validation_episodes)`` and
        ``seeds.test_seeds(test_episodes)``.
    Returns:
      The results dict written to ``results.json``.
    """
    from hclm_jax import runtime as runtime_lib

    t_start = time.perf_counter()
    task_obj = task_name if isinstance(task_name, Task) else None
    task_name = task_obj.name if task_obj is not None else task_name
    run_dir = Path(run_dir)
    results_path = run_dir / RESULTS_FILE
    if results_path.exists() and not resume:
        raise FileExistsError(f"{results_path} exists; choose another run directory or resume")
    policy_obj, option_name = _resolve_pick_place(task_name, config, pick_place_policy)
    hc = config.hrl
    ckpt_cfg = {"task": task_name, **config.checkpoint_config()}
    mgr = checkpoints.CheckpointManager(run_dir / "checkpoints", ckpt_cfg, metric=BEST_METRIC)
    latest = mgr.latest_step()
    if latest is not None and not resume:
        raise checkpoints.CheckpointError(
            f"{mgr.root} already holds checkpoints (latest epoch {latest}); pass resume=True "
            "(--resume) to continue, or choose another run directory")
    rt = _runtime_for(task_obj if task_obj is not None else task_name, config, policy_obj)
    resumed_from = None
    if latest is not None:
        tree, _ = mgr.restore(abstract_checkpoint(config), "latest")
        train_state = jax.tree_util.tree_map(jnp.asarray, tree["train_state"])
        epoch, run_key = int(tree["epoch"]), jnp.asarray(tree["rng"], jnp.uint32)
        episodes_started, env_steps = int(tree["episodes_started"]), int(tree["env_steps"])
        updates = int(tree["updates"])
        resumed_from = epoch
    else:
        run_key = jax.random.PRNGKey(config.seed)
        train_state = hrl.init_train_state(jax.random.fold_in(run_key, 0), config.train,
                                           _example_obs(config), variables=init_variables)
        epoch = episodes_started = env_steps = updates = 0
    val_seeds = (seeds_lib.validation_seeds(hc.validation_episodes) if validation_seeds is None
                 else np.asarray(validation_seeds, np.int64))
    tst_seeds = (seeds_lib.test_seeds(hc.test_episodes) if test_seeds is None
                 else np.asarray(test_seeds, np.int64))
    writer = metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir))
    k_act, k_upd = jax.random.fold_in(run_key, 1), jax.random.fold_in(run_key, 2)
    exp = hc.exploration
    eps_high = jnp.float32(exploration.high_level_epsilon(exp, training=True))
    b = config.num_envs
    replay_state = rt.buffer.init()
    state = None
    ep = {}  # per-world counters of the running episodes
    bar = metrics_lib.progress_bar(hc.epochs * hc.episodes_per_epoch,
                                   epoch * hc.episodes_per_epoch, "HCLM episodes", config.progress)
    stopped_by_time_budget = False
    metrics_lib.status(f"HCLM on {task_name}: epochs {epoch + 1}..{hc.epochs} of "
                       f"{hc.episodes_per_epoch} episodes, {b} worlds, option: {option_name}; "
                       "compiling the env step, DLAN's policy and update")
    while epoch < hc.epochs:
        if epoch_callback is not None:  # a host copy: the device state is donated to updates
            epoch_callback(epoch, jax.device_get(train_state))
        t_epoch = time.perf_counter()
        if state is None:  # fresh worlds (start, or resume)
            keys, _ = _episode_keys(episodes_started, b)
            episodes_started += b
            state = rt.reset(keys)
            ep = {k: np.zeros(b) for k in ("reward", "push", "pick")}
        finished = {k: [] for k in ("success", "length", "reward", "push", "pick")}
        sums = {k: 0.0 for k in _UPDATE_METRICS}
        n_upd = n_failed = n_clipped = n_random = n_fallback = n_push = steps_epoch = 0
        while len(finished["success"]) < hc.episodes_per_epoch:
            frac = len(finished["success"]) / hc.episodes_per_epoch
            eps_push = exploration.push_epsilon(jnp.float32(epoch + frac), exp, training=True)
            beta = hc.replay.beta_start + (hc.replay.beta_end - hc.replay.beta_start) * min(
                (epoch + frac) / hc.epochs, 1.0)
            action, rec = rt.policy(train_state.variables, jax.random.fold_in(k_act, env_steps),
                                    state, eps_high, eps_push)
            new, info = rt.step(state, action)
            failed = info["physics_failed"]
            terminal = new.success | info["task_failed"] | failed
            rgb_t, height_t = rt.view(new.obs.rgb, new.obs.height)
            items = {"rgb_tm1": rec["rgb"], "height_tm1": rec["height"], "rgb_t": rgb_t,
                     "height_t": height_t, "a_high": rec["a_high"], "push_k": rec["push_k"],
                     "push_u": rec["push_u"], "push_v": rec["push_v"],
                     "is_random_push": rec["is_random_push"],
                     "r_t": jnp.where(failed, 0.0, new.reward).astype(jnp.float32),
                     "done_t": terminal}
            train_state, replay_state, s, n = rt.store_and_update(
                train_state, replay_state, jax.random.fold_in(k_upd, env_steps), items, failed,
                jnp.int32(epoch), jnp.float32(beta))
            n = int(n)
            if env_steps == 0 or (resumed_from is not None and steps_epoch == 0):
                log.info("first batched step done (compiles included) at %.1f s",
                         time.perf_counter() - t_start)
                metrics_lib.status(f"HCLM: first batched env step and update done (compiled) "
                                   f"after {time.perf_counter() - t_start:.0f} s")
            if n:
                for k, v in jax.device_get(s).items():
                    sums[k] += float(v)
            n_upd += n
            env_steps += 1
            steps_epoch += 1
            # host bookkeeping
            prim = np.asarray(action.primitive)
            failed_np = np.asarray(failed)
            done = np.asarray(new.done)
            ep["reward"] += np.nan_to_num(np.asarray(new.reward)) * ~failed_np
            ep["push"] += prim == PUSH
            ep["pick"] += prim == PICK_PLACE
            n_failed += int(failed_np.sum())
            n_clipped += int(np.asarray(info["action_clipped"]).sum())
            n_push += int((prim == PUSH).sum())
            n_random += int((np.asarray(rec["is_random_push"]) & (prim == PUSH)).sum())
            n_fallback += int(np.asarray(rec["fallback"]).sum())
            if done.any():
                succ, length = np.asarray(new.success), np.asarray(new.steps)
                for i in np.nonzero(done)[0]:
                    finished["success"].append(bool(succ[i]) and not failed_np[i])
                    finished["length"].append(int(length[i]))
                    for k in ("reward", "push", "pick"):
                        finished[k].append(float(ep[k][i]))
                        ep[k][i] = 0.0
                bar.update(int(done.sum()))
                keys, _ = _episode_keys(episodes_started, b)
                # Worlds that are done take the next unused seeds, in world order.
                order = np.cumsum(done) - 1
                keys = keys[np.where(done, order, 0)]
                episodes_started += int(done.sum())
                state = rt.select(jnp.asarray(done), rt.reset(keys), new)
            else:
                state = new
        train_wall = time.perf_counter() - t_epoch
        record = {"epoch": epoch + 1, "train/episodes": len(finished["success"]),
                  "train/success_rate": float(np.mean(finished["success"])),
                  "train/mean_episode_length": float(np.mean(finished["length"])),
                  "train/mean_reward": float(np.sum(finished["reward"]) / max(np.sum(finished["length"]), 1)),
                  "train/push_count": float(np.mean(finished["push"])),
                  "train/pick_place_count": float(np.mean(finished["pick"])),
                  "train/random_push_fraction": n_random / max(n_push, 1),
                  "train/fallback_pushes": n_fallback, "train/physics_failures": n_failed,
                  "train/actions_clipped": n_clipped, "train/env_steps": steps_epoch * b,
                  "train/env_steps_per_s": steps_epoch * b / max(train_wall, 1e-9),
                  "train/updates": n_upd, "train/updates_total": updates + n_upd,
                  "train/replay_size": int(replay_state.size),
                  "train/epsilon_push": float(eps_push), "train/beta": beta,
                  "train/wall_s": train_wall}
        record.update({k: (v / n_upd if n_upd else None) for k, v in sums.items()})
        updates += n_upd
        epoch += 1
        log.info("epoch %d trained in %.1f s (%d env steps, %d updates)", epoch, train_wall,
                 steps_epoch * b, n_upd)
        metrics_lib.status(
            f"HCLM epoch {epoch}/{hc.epochs} trained in {train_wall:.0f} s: train success "
            f"{record['train/success_rate']:.2f}, length {record['train/mean_episode_length']:.2f}, "
            f"pushes {record['train/push_count']:.2f}, {n_upd} updates; validating on "
            f"{len(val_seeds)} episodes")
        ev = evaluate(rt, train_state.variables, val_seeds, jax.random.fold_in(run_key, 3))
        log.info("epoch %d validated: success %.2f in %.1f s", epoch, ev["success_rate"],
                 ev["wall_s"])
        metrics_lib.status(
            f"HCLM epoch {epoch}: validation success {ev['success_rate']:.2f}, length "
            f"{ev['mean_episode_length']:.2f}, pushes {ev['push_count']:.2f}, pick&places "
            f"{ev['pick_place_count']:.2f} ({ev['wall_s']:.0f} s)")
        record.update(_eval_metrics("eval", ev))
        mgr.save(epoch, _ckpt_tree(train_state, epoch, run_key, episodes_started, env_steps,
                                   updates), {k: v for k, v in record.items() if k.startswith("eval/")})
        writer.write(epoch, record)
        curves.write_learning_curve(run_dir, f"{method_name(config, option_name)} on {task_name} "
                                             f"({config.preset} preset)")
        bar.set_postfix(val_success=f"{ev['success_rate']:.2f}")
        if config.time_budget_s > 0 and time.perf_counter() - t_start > config.time_budget_s:
            stopped_by_time_budget = epoch < hc.epochs
            break
    bar.close()
    # -- test the best checkpoint
    best = mgr.best_step()
    tree, meta = mgr.restore(abstract_checkpoint(config), "best")
    best_vars = jax.tree_util.tree_map(jnp.asarray, tree["train_state"]).variables
    metrics_lib.status(f"HCLM: testing the best checkpoint (epoch {best}) on {len(tst_seeds)} "
                       "test episodes")
    test = evaluate(rt, best_vars, tst_seeds, jax.random.fold_in(run_key, 4))
    metrics_lib.status(f"HCLM test: success {test['success_rate']:.2f}, length "
                       f"{test['mean_episode_length']:.2f}, pushes {test['push_count']:.2f} "
                       f"({test['wall_s']:.0f} s)")
    writer.write(epoch, _eval_metrics("test", test))
    ts_cfg = config.train.dlan.two_stream
    results = {
        "task": task_name, "method": method_name(config, option_name),
        "preset": config.preset, "scale": presets.scale_of(config.preset),
        "pick_place_option_kind": "oracle" if option_name.startswith(ORACLE) else "bc",
        "test_success_rate": test["success_rate"],
        "test_mean_episode_length": test["mean_episode_length"],
        "test_mean_reward": test["mean_reward"], "test_episodes": test["episodes"],
        "test_push_count": test["push_count"], "test_pick_place_count": test["pick_place_count"],
        "test_physics_failures": test["physics_failures"],
        "test_seeds": [int(s) for s in tst_seeds], "test_success": test["success"],
        "test_length": test["length"],
        "validation_seeds": [int(s) for s in val_seeds],
        "train_seeds": {"first": 0, "count": int(episodes_started),
                        "rule": "seeds.train_seeds(count): even seeds 0, 2, ..."},
        "best_epoch": int(best), "best_validation_success_rate":
            meta.get("metrics", {}).get(BEST_METRIC),
        "epochs": int(epoch), "stopped_by_time_budget": stopped_by_time_budget,
        "env_steps": int(env_steps) * b, "updates": int(updates),
        "resumed_from_epoch": resumed_from,
        "clip_weights_used": bool(ts_cfg.use_clip),
        "clip_weights": ts_cfg.clip_weights if ts_cfg.use_clip else None,
        "pick_place_option": option_name,
        "obs_stride": config.obs_stride,
        "device": runtime_lib.device_description(),
        "config": checkpoints.to_jsonable(config),
    }
    pp_only = None
    if config.compare_pick_place_only and len(tst_seeds):
        from hclm_jax.training import rollout

        metrics_lib.status(f"running the pick&place option alone (Pick&Place-only) on the same "
                           f"{len(tst_seeds)} test episodes")
        out = rollout.run_episodes(rt.env, rt.pick_place_policy, tst_seeds, b)
        pp_only = {"success_rate": float(np.mean(out.success)),
                   "mean_episode_length": float(np.mean(out.length))}
        results.update({"pick_place_only_success_rate": pp_only["success_rate"],
                        "pick_place_only_mean_episode_length": pp_only["mean_episode_length"],
                        "pick_place_only_success": [bool(x) for x in out.success]})
        writer.write(epoch, metrics_lib.flatten("test_pick_place_only", pp_only))
    n = test["episodes"]
    results["summary"] = (
        f"{results['method']} ({config.preset} preset, option: {option_name}) solved "
        f"{round(test['success_rate'] * n)} of {n} {task_name} test episodes (mean length "
        f"{test['mean_episode_length']:.2f}, {test['push_count']:.2f} pushes per episode)"
        + ("" if pp_only is None else
           f"; the option alone (Pick&Place-only) solved {round(pp_only['success_rate'] * n)} "
           f"of the same {n} (mean length {pp_only['mean_episode_length']:.2f})") + ".")
    if not ts_cfg.use_clip:
        results["note"] = ("no CLIP weights: DLAN's RGB stream is the lighter encoder trained from "
                           "scratch (TwoStreamConfig.use_clip=False), not CLIP RN50")
    results.update(metrics_lib.timing_fields(time.perf_counter() - t_start, writer.wall_time()))
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoints.write_json(results_path, results)
    curves.write_learning_curve(run_dir, f"{results['method']} on {task_name} "
                                         f"({config.preset} preset)")
    return results


def is_hclm_checkpoint(path) -> bool:
    """True if ``path`` (run, checkpoints or step directory) holds an HCLM (DLAN) checkpoint."""
    try:
        saved = checkpoints.load_config(checkpoints.checkpoint_root(path))
    except checkpoints.CheckpointError:
        return False
    return isinstance(saved, dict) and "train" in saved and "num_envs" in saved


def load_run(run_dir: str | os.PathLike, task_name: str | None = None, step: int | str = "best"):
    """A saved HCLM run, ready to act: (train state, config, checkpoint meta, task name, the
    pick&place option (policy or "oracle"), its description).

    The run's ``results.json`` names the task (the default ``task_name``) and the option (the
    scripted oracle, or the BC run it was trained with, loaded here). ``task_name`` must share
    the run's clean task.
    Raises:
      checkpoints.CheckpointError: no or a corrupt checkpoint, or no results.json.
      ValueError: ``task_name`` has another clean task.
    """
    root = checkpoints.checkpoint_root(Path(run_dir))
    results_path = root.parent / RESULTS_FILE
    if not results_path.exists():
        raise checkpoints.CheckpointError(
            f"{results_path} is missing: evaluate a finished HCLM run (its results.json names "
            "the task and the pick&place option), or finish it with --resume")
    saved = json.loads(results_path.read_text())
    task_name = task_name or saved["task"]
    if clean_task_name(task_name) != clean_task_name(saved["task"]):
        raise ValueError(f"{run_dir} was trained on {saved['task']!r}; its option cannot run "
                         f"{task_name!r}")
    state, config, meta = load_train_state(root, step)
    option = saved.get("pick_place_option", "")
    if option.startswith(ORACLE):
        return state, config, meta, task_name, ORACLE, option
    config = dataclasses.replace(config, pick_place_checkpoint=saved["config"]["pick_place_checkpoint"])
    policy, option = _resolve_pick_place(task_name, config, None)
    return state, config, meta, task_name, policy, option


def evaluate_run(run_dir: str | os.PathLike, task_name: str | Task | None = None, episodes: int = 100,
                 step: int | str = "best", split: str = "test",
                 n_additional: int | None = None) -> dict:
    """Greedy evaluation of a saved HCLM run, e.g. on more clutter (paper Table III).

    Args:
      run_dir: an HCLM run directory (``checkpoints/`` and ``results.json`` inside); its
        ``results.json`` names the task and the pick&place option (the BC run or the oracle).
      task_name: task to run (default: the run's); a cluttered task with the same clean task,
        or a ``Task`` object (then ``n_additional`` must be None).
      episodes: episodes on ``split`` seeds, ``num_envs`` at a time.
      step: "best", "latest" or an epoch.
      split: "test" or "validation".
      n_additional: grey cubes in the scene (``ClutterConfig.n_additional``, 6..16; default:
        the task's default). The paper trains with 6 and tests 6..16.
    Returns:
      ``evaluate``'s dict plus task, method (``method_name``), n_additional, epoch,
      pick_place_option.
    Raises:
      checkpoints.CheckpointError: no or a corrupt checkpoint, or no results.json.
    """
    from hclm_jax.env import tasks

    task_obj = task_name if isinstance(task_name, Task) else None
    state, config, meta, task_name, policy, option = load_run(
        run_dir, task_obj.name if task_obj is not None else task_name, step)
    cluttered = task_name.startswith(tasks.CLUTTERED_PREFIX)
    if n_additional is not None and (task_obj is not None or not cluttered):
        raise ValueError("n_additional applies to named cluttered tasks only")
    if task_obj is not None:
        task, n_cubes = task_obj, None
    else:
        task_cfg = tasks.config_with_clutter(task_name, n_additional)
        task = task_name if n_additional is None else tasks.make(task_name, task_cfg)
        n_cubes = int(task_cfg.clutter.n_additional) if cluttered else 0
    rt = _runtime_for(task, config, policy)
    split_seeds = (seeds_lib.test_seeds if split == "test" else seeds_lib.validation_seeds)(episodes)
    ev = evaluate(rt, state.variables, split_seeds)
    return {"task": task_name, "method": method_name(config, option), "n_additional": n_cubes,
            "epoch": int(meta["step"]), "pick_place_option": option, **ev}


# -- the whole pipeline (body of ``python -m experiments.train --method hclm``) ------------------

# ``experiments.train --ablation NAME``: HRLConfig overrides of the paper's Table IV ablations
# ("alternating": HCLM's push option under the alternating high level of RoManNet-demo).
ABLATIONS = {"no-tsus": {"use_tsus": False}, "no-seq": {"use_seq": False},
             "no-hierarchy": {"high_level": "implicit-greedy"},
             "alternating": {"high_level": "alternating"}}
_HIGH_LEVEL_SUFFIX = {"learned": "", "implicit-greedy": "-no-hierarchy",
                      "alternating": "-alternating"}


HRL_METHODS = ("hclm", "romannet-demo")


def as_method(config: HCLMConfig, method: str) -> HCLMConfig:
    """``config`` turned into an HRL method of ``HRL_METHODS``.

    - ``hclm``: unchanged.
    - ``romannet-demo`` (paper V-B, DESIGN section 9): the same frozen BC pick&place option,
      the alternating high level, and a GR-ConvNet push network (``DLANConfig.push_network``;
      width 32 as RoManNet, or the small preset's DLAN width at a reduced resolution) trained
      by Q-learning with RoManNet's TPG target (``hrl_config.TPG_CONFIG``). Ours: RoManNet's LAE
      exploration is not modelled (pushes explore with HCLM's epsilon schedule).
    """
    if method not in HRL_METHODS:
        raise ValueError(f"unknown HRL method {method!r}; valid: {', '.join(HRL_METHODS)}")
    if method == "hclm":
        return config
    width = 32 if config.obs_stride == 1 else config.train.dlan.two_stream.depth_width
    dl = dataclasses.replace(config.train.dlan, push_network="grconvnet",
                             grconvnet=dataclasses.replace(config.train.dlan.grconvnet, width=width))
    hc = dataclasses.replace(config.hrl, high_level="alternating", seq=TPG_CONFIG)
    return dataclasses.replace(config, train=dataclasses.replace(config.train, dlan=dl, hrl=hc))


def method_name(config: HCLMConfig, option_name: str = "") -> str:
    """``hclm``, or with the suffixes of the ablations of Table IV: ``-no-hierarchy``,
    ``-alternating``, ``-no-tsus``, ``-no-seq``, ``-original-transporter`` (the option is a BC
    run of ``--method transporter``); ``romannet-demo`` for ``as_method(c, "romannet-demo")``."""
    hc = config.hrl
    option = "-original-transporter" if option_name.startswith("bc transporter") else ""
    if (config.train.dlan.push_network == "grconvnet" and hc.high_level == "alternating"
            and hc.seq == TPG_CONFIG):
        return "romannet-demo" + option
    grconv = "-grconvnet" if config.train.dlan.push_network == "grconvnet" else ""
    tpg = "-tpg" if hc.use_seq and hc.seq.region == "square" else ""
    tsus = "" if hc.use_tsus or not hc.learns_high_level else "-no-tsus"
    return ("hclm" + _HIGH_LEVEL_SUFFIX[hc.high_level] + tsus + ("" if hc.use_seq else "-no-seq")
            + grconv + tpg + option)


def clean_task_name(task_name: str) -> str:
    """``cluttered-X`` -> ``X`` (the task whose BC pick&place option HCLM freezes)."""
    from hclm_jax.env import tasks

    p = tasks.CLUTTERED_PREFIX
    return task_name[len(p):] if task_name.startswith(p) else task_name


def run_pipeline(task_name: str, preset: str = "default", run_dir: str | os.PathLike | None = None,
                 data_dir: str | os.PathLike = "data/demos", clip_weights: str | None = None,
                 resume: bool = False, progress: bool = True,
                 pick_place_checkpoint: str | None = None,
                 bc_run_dir: str | os.PathLike | None = None,
                 bc_time_budget_s: float | None = None, method: str = "hclm",
                 settings: Sequence[str] = (), **overrides) -> dict:
    """Demos (if missing) -> two-stream BC of the clean task (if missing) -> HCLM (or another
    method of ``HRL_METHODS``, ``as_method``) -> test.

    Args:
      task_name: cluttered task, e.g. ``cluttered-block-insertion``.
      preset: ``small``, ``cpu`` or ``default``, used for both the BC run and HCLM.
      run_dir: HCLM run directory (default ``runs/<task>-hclm``).
      data_dir: where demo datasets live (``bc_train.default_dataset_path``).
      clip_weights: CLIP RN50 .npz for the BC option and DLAN (None: lighter RGB encoder).
      resume: continue a killed HCLM run (a BC run without results is always resumed).
      pick_place_checkpoint: an existing BC run to use; default ``bc_run_dir``, trained first
        when it has no ``results.json``.
      bc_run_dir: default ``runs/<clean task>-two-stream`` (``experiments.train``'s BC default).
      bc_time_budget_s: ``TrainConfig.time_budget_s`` of the BC run, if one is trained.
      settings: dotted ``KEY=VALUE`` overrides of the HCLM config (``hclm_jax.overrides``,
        ``experiments.train --set``), applied last.
      overrides: ``num_envs``, ``seed``, ``time_budget_s`` (HCLMConfig) and ``epochs``, ``episodes_per_epoch``,
        ``validation_episodes``, ``test_episodes``, ``use_tsus``, ``use_seq``, ``high_level``,
        ``learning_rate`` (HRLConfig; the last three select the ablations of ``ABLATIONS``); None values are
        ignored.
    """
    from hclm_jax.training import bc_train

    clean = clean_task_name(task_name)
    if pick_place_checkpoint is None:
        bc_dir = Path(bc_run_dir or f"runs/{clean}-two-stream")
        if not (bc_dir / RESULTS_FILE).exists():
            bc_cfg = bc_train.preset_config(preset, clean, "two-stream", clip_weights,
                                            time_budget_s=bc_time_budget_s)
            dataset = bc_train.default_dataset_path(data_dir, clean, bc_cfg.n_demos)
            bc_train.run_experiment(bc_cfg, bc_dir, dataset,
                                    resume=(bc_dir / "checkpoints").exists(), progress=progress)
        pick_place_checkpoint = str(bc_dir)
    top = {k: overrides.pop(k) for k in ("num_envs", "seed", "time_budget_s") if k in overrides}
    hrl_kw = {k: overrides.pop(k) for k in ("epochs", "episodes_per_epoch", "validation_episodes",
                                            "test_episodes", "use_tsus", "use_seq",
                                            "high_level", "learning_rate")
              if k in overrides}
    if overrides:
        raise ValueError(f"unknown overrides {sorted(overrides)}")
    cfg = preset_config(preset, pick_place_checkpoint, clip_weights, progress=progress, **top)
    cfg = overrides_lib.apply(as_method(with_hrl(cfg, **hrl_kw), method), settings)
    return run_hclm(task_name, cfg, run_dir or f"runs/{task_name}-{method}", resume=resume)
