"""One training epoch of HCLM's hierarchical loop as a function of its carry (issue 14 item 2).

``train_epoch(rt, config, carry, epoch, keys, fresh, bar) -> (carry, record)`` runs batched env
steps until the run's training episodes ended reach ``(epoch + 1) * episodes_per_epoch``
(``epoch_quota``) and returns the new carry and the
epoch's ``train/...`` metrics; ``hrl_train.run_hclm`` owns everything around it (restore,
validation, checkpoints, test, results). Nothing outside ``LoopCarry`` survives from one epoch
to the next, so a checkpoint of the carry (``hrl_train``'s ``resume`` item) is a complete resume.

One batched env step (``HCLMConfig.num_envs`` worlds, all always running: done worlds refill)
----------------------------------------------------------------------------------------------
1. ``policy_step`` (jitted, ``hrl_runtime``): DLAN's ``hrl.act`` on the observation seen by DLAN
   (the heightmap sampled every ``obs_stride`` pixels, ``dlan_view``) chooses push or pick&place
   (epsilon ``high_level_epsilon_train`` = 1 in training, the paper's) and a push (argmax, or
   random with the push epsilon, marked ``is_random`` for TSUS). The push becomes
   ``Action(PUSH, p0, rot=k)`` with p0 = ``dlan.map_to_image_pixel`` scaled back to the heightmap
   (``dlan_to_env_pixel``) and rot = bin k of 12. Pick&place runs the frozen option
   ``pick_place_policy(key, state) -> (Action, valid)`` (vmapped). **Ours:** when the option
   refuses (``valid`` False, e.g. the oracle sees no target) the env executes the push instead
   and the transition is stored as a push.
2. The env step (``BatchedEnv``'s jitted step); the STP reward is the env's ``state.reward``
   (weights ``HRLConfig.push_reward_weight`` / ``pick_place_reward_weight`` passed to the env).
3. ``store_and_update`` (two jitted programs, ``store`` and ``sampled_update``, the loop between
   them in Python): the ``num_envs`` transitions go into the prioritized replay (o_tm1 and o_t
   as uint8 RGB + float16 height at DLAN's resolution, a_high, push k/u/v in the push-map frame,
   is_random, reward, terminal); transitions of physics-failed worlds get priority 0 (never
   sampled). Then ``updates_per_step * num_envs`` updates (``hrl_config.updates_at``: a
   fractional rate spread evenly over the steps; ``hrl.update_step`` on replay
   samples with importance weights; new priorities written back), once the replay holds
   ``replay.min_size`` transitions.
4. Worlds that are done start the next unused train episodes, in world order, from
   ``FreshWorlds`` (one batched reset draws the next ``num_envs`` episodes at once, so a step
   where some worlds end does not reset the whole batch).

The terminal flag of a transition is success, task failure or physics failure, not the
episode's step limit (a time limit is not a terminal state; bootstrapping is gated by eta anyway).

Python runs once per batched env step (host reads of done flags, then refill of done worlds),
not only at epoch boundaries as STYLE prefers: auto-reset inside one ``lax.scan`` would run the
reset (whose clutter settling costs about a primitive) for every world at every step under
``vmap``, and would compile the MJX step a second time beside the one evaluation uses.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import sharding
from hclm_jax.algorithms import exploration
from hclm_jax.algorithms.hrl import HRLTrainState
from hclm_jax.algorithms.hrl_config import updates_at
from hclm_jax.env.env import PICK_PLACE, PUSH, EnvState
from hclm_jax.training import interrupts
from hclm_jax.training.hclm_config import HCLMConfig
from hclm_jax.training.hrl_runtime import _UPDATE_METRICS, FreshWorlds

EPISODE_SUMS = ("reward", "push", "pick")  # per-world sums of the running episodes


@dataclasses.dataclass
class LoopCarry:
    """Everything one epoch reads from the last and hands to the next.

    Attributes:
      train_state: DLAN's ``HRLTrainState`` (online / target params, optimizer state).
      replay: the prioritized replay's state (``replay.ReplayState``).
      worlds: the ``num_envs`` worlds in training, [num_envs] ``EnvState``; None: draw fresh
        episodes first (a new run, or a resume without the worlds).
      episode_sums: ``EPISODE_SUMS`` -> float64 [num_envs], the running episodes' sums.
      episodes_started: training episodes begun over the run (the next world draws this one).
      env_steps: batched env steps over the run (the policy / update keys fold it in).
      updates: gradient updates over the run.
    """

    train_state: HRLTrainState
    replay: Any
    worlds: EnvState | None
    episode_sums: dict[str, np.ndarray]
    episodes_started: int = 0
    env_steps: int = 0
    updates: int = 0


def train_epoch(rt, config: HCLMConfig, carry: LoopCarry, epoch: int, k_act: jax.Array,
                k_upd: jax.Array, fresh: FreshWorlds, bar,
                on_first_step=None) -> tuple[LoopCarry, dict]:
    """Train for one epoch: batched env steps until the run has ended ``(epoch + 1) *
    episodes_per_epoch`` episodes (``epoch_quota``).

    Args:
      rt: the ``hrl_runtime`` runtime (jitted policy, env step, view, store-and-update).
      config: the run's ``HCLMConfig``.
      carry: the state after the previous epoch (not modified; the device arrays it holds are
        donated to the updates, so only the returned carry is valid afterwards).
      epoch: 0-based epoch n (TSUS's stage and the epsilon / beta schedules read it).
      k_act, k_upd: the run's policy and update keys; step t uses ``fold_in(k, env_steps)``.
      fresh: the reset states of the next episodes (``FreshWorlds``).
      bar: progress bar over episodes (``metrics.progress_bar``), updated per ended episode.
      on_first_step: called with no argument after this call's first batched step and update
        (the run's status line "compiled after N s").
    Returns:
      (new carry, record): the record's ``train/...`` metrics of the epoch, without ``epoch``.
    """
    hc, b = config.hrl, config.num_envs
    exp = hc.exploration
    # Keys and scalars go in replicated, beside worlds that may span several processes.
    eps_high = sharding.replicate(jnp.float32(exploration.high_level_epsilon(exp, training=True)))
    t_epoch = time.perf_counter()
    train_state, replay_state, state = carry.train_state, carry.replay, carry.worlds
    episodes_started, env_steps = carry.episodes_started, carry.env_steps
    tally = EpochTally(carry.episode_sums, b)
    if state is None:  # fresh worlds (start, or resume without them)
        state = fresh.fill(np.ones(b, bool), None, episodes_started)
        episodes_started += b
        tally.ep = {k: np.zeros(b) for k in EPISODE_SUMS}
    quota, surplus = epoch_quota(config, epoch, carry.episodes_started)
    eps_push, beta = None, None
    while tally.episodes < quota:
        interrupts.check()  # SIGTERM / Ctrl-C stop the run here (experiments.train)
        eps_push, beta = schedules(config, epoch, surplus + tally.episodes)
        k_step, k_update, eps, epoch_arr, beta_arr = sharding.replicate((
            jax.random.fold_in(k_act, env_steps), jax.random.fold_in(k_upd, env_steps),
            jnp.float32(eps_push), jnp.int32(epoch), jnp.float32(beta)))
        action, rec = rt.policy(train_state.variables, k_step, state, eps_high, eps)
        new, info = rt.step(state, action)
        items, failed = transition_items(rt.view, rec, new, info)
        train_state, replay_state, s, n = rt.store_and_update(
            updates_at(env_steps, hc.updates_per_step, b), train_state, replay_state, k_update,
            items, failed, epoch_arr, beta_arr)
        if tally.steps == 0 and on_first_step is not None:
            on_first_step()
        tally.add_updates(int(n), s)
        env_steps += 1
        done = tally.step(sharding.to_host({"primitive": action.primitive, "failed": failed,
                                          "done": new.done, "reward": new.reward,
                                          "success": new.success, "steps": new.steps,
                                          "clipped": info["action_clipped"],
                                          "is_random": rec["is_random_push"],
                                          "fallback": rec["fallback"]}))
        if done.any():
            bar.update(int(done.sum()))
            # Worlds that are done take the next unused seeds, in world order.
            state = fresh.fill(done, new, episodes_started)
            episodes_started += int(done.sum())
        else:
            state = new
    record = tally.record(time.perf_counter() - t_epoch, carry.updates,
                          int(replay_state.size), eps_push, beta)
    out = LoopCarry(train_state=train_state, replay=replay_state, worlds=state,
                    episode_sums=tally.ep, episodes_started=episodes_started, env_steps=env_steps,
                    updates=carry.updates + tally.n_upd)
    return out, record


def epoch_quota(config: HCLMConfig, epoch: int, episodes_started: int) -> tuple[int, int]:
    """(episodes epoch ``epoch`` (0-based) must end, episodes the run ended beyond the previous
    epochs' share) for a carry whose ``episodes_started`` is given at the epoch's start.

    Every world always runs an episode (done worlds refill), so the run has ended
    ``episodes_started - num_envs`` episodes (0 before the first fill); the episodes of a
    resume's abandoned worlds count as never ended. An epoch ends at the first batched step
    where the run's ended episodes reach ``(epoch + 1) * episodes_per_epoch``, so the steps that
    end several episodes at once do not add up over the epochs: 20 epochs of 100 episodes are
    2000 episodes and at most ``num_envs - 1`` more, where counting each epoch from 0 ended 2607 at
    100 worlds and episodes of two steps (session 32, one H200). At least one episode. With one
    world (the ``cpu`` preset) every epoch ends exactly ``episodes_per_epoch``, as before."""
    per = config.hrl.episodes_per_epoch
    ended = max(int(episodes_started) - config.num_envs, 0)
    surplus = ended - epoch * per
    return max(per - surplus, 1), surplus


def schedules(config: HCLMConfig, epoch: int, episodes_done: int) -> tuple:
    """(push epsilon, PER beta) of a training step in epoch ``epoch`` (0-based) after
    ``episodes_done`` of its episodes: both follow the fractional epoch n + done / per epoch."""
    hc = config.hrl
    t = epoch + episodes_done / hc.episodes_per_epoch
    eps_push = float(exploration.push_epsilon(jnp.float32(t), hc.exploration, training=True))
    beta = hc.replay.beta_start + (hc.replay.beta_end - hc.replay.beta_start) * min(
        t / hc.epochs, 1.0)
    return eps_push, beta


def transition_items(view, rec: dict, new: EnvState, info: dict) -> tuple[dict, jax.Array]:
    """(replay items of one batched step, physics-failed mask) from the policy's record, the
    stepped worlds and the step's info (leading axes [B] or [S, B])."""
    failed = info["physics_failed"]
    terminal = new.success | info["task_failed"] | failed
    rgb_t, height_t = view(new.obs.rgb, new.obs.height)
    items = {"rgb_tm1": rec["rgb"], "height_tm1": rec["height"], "rgb_t": rgb_t,
             "height_t": height_t, "a_high": rec["a_high"], "push_k": rec["push_k"],
             "push_u": rec["push_u"], "push_v": rec["push_v"],
             "is_random_push": rec["is_random_push"],
             "r_t": jnp.where(failed, 0.0, new.reward).astype(jnp.float32),
             "done_t": terminal}
    return items, failed


class EpochTally:
    """One seed's host bookkeeping over a training epoch: the running episodes' sums, the ended
    episodes and the epoch's counters, and the epoch's ``train/...`` record."""

    def __init__(self, episode_sums: dict, num_envs: int):
        self.b = num_envs
        self.ep = {k: np.array(v, np.float64, copy=True) for k, v in episode_sums.items()}
        self.finished = {k: [] for k in ("success", "length", "reward", "push", "pick")}
        self.sums = {k: 0.0 for k in _UPDATE_METRICS}
        self.n_upd = self.n_failed = self.n_clipped = self.n_random = 0
        self.n_fallback = self.n_push = self.steps = 0

    @property
    def episodes(self) -> int:
        return len(self.finished["success"])

    def add_updates(self, n: int, sums: dict) -> None:
        """Count ``n`` updates whose metric sums are ``sums`` (device scalars)."""
        if n:
            for k, v in jax.device_get(sums).items():
                self.sums[k] += float(v)
        self.n_upd += n

    def step(self, h: dict) -> np.ndarray:
        """Book one batched step from host arrays [B] (``primitive``, ``failed``, ``done``,
        ``reward``, ``success``, ``steps``, ``clipped``, ``is_random``, ``fallback``); returns
        the done mask [B]. Ended episodes are recorded and their worlds' sums zeroed."""
        prim, failed, done = (np.asarray(h[k]) for k in ("primitive", "failed", "done"))
        self.steps += 1
        self.ep["reward"] += np.nan_to_num(np.asarray(h["reward"])) * ~failed
        self.ep["push"] += prim == PUSH
        self.ep["pick"] += prim == PICK_PLACE
        self.n_failed += int(failed.sum())
        self.n_clipped += int(np.asarray(h["clipped"]).sum())
        self.n_push += int((prim == PUSH).sum())
        self.n_random += int((np.asarray(h["is_random"]) & (prim == PUSH)).sum())
        self.n_fallback += int(np.asarray(h["fallback"]).sum())
        succ, length = np.asarray(h["success"]), np.asarray(h["steps"])
        for i in np.nonzero(done)[0]:
            self.finished["success"].append(bool(succ[i]) and not failed[i])
            self.finished["length"].append(int(length[i]))
            for k in EPISODE_SUMS:
                self.finished[k].append(float(self.ep[k][i]))
                self.ep[k][i] = 0.0
        return done

    def record(self, wall_s: float, updates_before: int, replay_size: int, eps_push,
               beta) -> dict:
        """The epoch's ``train/...`` metrics (no ``epoch`` key)."""
        f = self.finished
        record = {"train/episodes": self.episodes,
                  "train/success_rate": float(np.mean(f["success"])),
                  "train/mean_episode_length": float(np.mean(f["length"])),
                  "train/mean_reward": float(np.sum(f["reward"]) / max(np.sum(f["length"]), 1)),
                  "train/push_count": float(np.mean(f["push"])),
                  "train/pick_place_count": float(np.mean(f["pick"])),
                  "train/random_push_fraction": self.n_random / max(self.n_push, 1),
                  "train/fallback_pushes": self.n_fallback,
                  "train/physics_failures": self.n_failed,
                  "train/actions_clipped": self.n_clipped,
                  "train/env_steps": self.steps * self.b,
                  "train/env_steps_per_s": self.steps * self.b / max(wall_s, 1e-9),
                  "train/updates": self.n_upd, "train/updates_total": updates_before + self.n_upd,
                  "train/replay_size": replay_size,
                  "train/epsilon_push": None if eps_push is None else float(eps_push),
                  "train/beta": beta, "train/wall_s": wall_s}
        record.update({k: (v / self.n_upd if self.n_upd else None) for k, v in self.sums.items()})
        return record


def status_line(epoch: int, epochs: int, record: dict, n_validation: int) -> str:
    """The run's status line after training epoch ``epoch`` (1-based) of ``epochs``."""
    return (f"HCLM epoch {epoch}/{epochs} trained in {record['train/wall_s']:.0f} s: train "
            f"success {record['train/success_rate']:.2f}, length "
            f"{record['train/mean_episode_length']:.2f}, pushes {record['train/push_count']:.2f}, "
            f"{record['train/updates']} updates; validating on {n_validation} episodes")
