"""One training epoch of HCLM's hierarchical loop as a function of its carry (issue 14 item 2).

``train_epoch(rt, config, carry, epoch, keys, fresh, bar) -> (carry, record)`` runs batched env
steps until ``episodes_per_epoch`` training episodes have ended and returns the new carry and the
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
   sampled). Then ``updates_per_step * num_envs`` updates (``hrl.update_step`` on replay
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

from hclm_jax.algorithms import exploration
from hclm_jax.algorithms.hrl import HRLTrainState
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
    """Train for one epoch: batched env steps until ``episodes_per_epoch`` episodes have ended.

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
    eps_high = jnp.float32(exploration.high_level_epsilon(exp, training=True))
    t_epoch = time.perf_counter()
    train_state, replay_state, state = carry.train_state, carry.replay, carry.worlds
    ep = {k: np.array(v, np.float64, copy=True) for k, v in carry.episode_sums.items()}
    episodes_started, env_steps = carry.episodes_started, carry.env_steps
    if state is None:  # fresh worlds (start, or resume without them)
        state = fresh.fill(np.ones(b, bool), None, episodes_started)
        episodes_started += b
        ep = {k: np.zeros(b) for k in EPISODE_SUMS}
    finished = {k: [] for k in ("success", "length", "reward", "push", "pick")}
    sums = {k: 0.0 for k in _UPDATE_METRICS}
    n_upd = n_failed = n_clipped = n_random = n_fallback = n_push = steps_epoch = 0
    eps_push, beta = None, None
    while len(finished["success"]) < hc.episodes_per_epoch:
        interrupts.check()  # SIGTERM / Ctrl-C stop the run here (experiments.train)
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
        if steps_epoch == 0 and on_first_step is not None:
            on_first_step()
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
                for k in EPISODE_SUMS:
                    finished[k].append(float(ep[k][i]))
                    ep[k][i] = 0.0
            bar.update(int(done.sum()))
            # Worlds that are done take the next unused seeds, in world order.
            state = fresh.fill(done, new, episodes_started)
            episodes_started += int(done.sum())
        else:
            state = new
    train_wall = time.perf_counter() - t_epoch
    record = {"train/episodes": len(finished["success"]),
              "train/success_rate": float(np.mean(finished["success"])),
              "train/mean_episode_length": float(np.mean(finished["length"])),
              "train/mean_reward": float(np.sum(finished["reward"])
                                         / max(np.sum(finished["length"]), 1)),
              "train/push_count": float(np.mean(finished["push"])),
              "train/pick_place_count": float(np.mean(finished["pick"])),
              "train/random_push_fraction": n_random / max(n_push, 1),
              "train/fallback_pushes": n_fallback, "train/physics_failures": n_failed,
              "train/actions_clipped": n_clipped, "train/env_steps": steps_epoch * b,
              "train/env_steps_per_s": steps_epoch * b / max(train_wall, 1e-9),
              "train/updates": n_upd, "train/updates_total": carry.updates + n_upd,
              "train/replay_size": int(replay_state.size),
              "train/epsilon_push": float(eps_push), "train/beta": beta,
              "train/wall_s": train_wall}
    record.update({k: (v / n_upd if n_upd else None) for k, v in sums.items()})
    out = LoopCarry(train_state=train_state, replay=replay_state, worlds=state, episode_sums=ep,
                    episodes_started=episodes_started, env_steps=env_steps,
                    updates=carry.updates + n_upd)
    return out, record


def status_line(epoch: int, epochs: int, record: dict, n_validation: int) -> str:
    """The run's status line after training epoch ``epoch`` (1-based) of ``epochs``."""
    return (f"HCLM epoch {epoch}/{epochs} trained in {record['train/wall_s']:.0f} s: train "
            f"success {record['train/success_rate']:.2f}, length "
            f"{record['train/mean_episode_length']:.2f}, pushes {record['train/push_count']:.2f}, "
            f"{record['train/updates']} updates; validating on {n_validation} episodes")
