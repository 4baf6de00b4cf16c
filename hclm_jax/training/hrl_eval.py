"""Evaluation of HCLM runs: greedy episodes on validation / test seeds (``evaluate``), DLAN
checkpoints (``abstract_checkpoint``, ``load_train_state``), and a finished run as a policy
(``load_run``, ``evaluate_run``: ``experiments.evaluate`` and ``experiments.render``).
``hrl_train`` re-exports every name.
"""
from __future__ import annotations

import dataclasses
import itertools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import sharding
from hclm_jax.algorithms import exploration, hrl
from hclm_jax.algorithms.hrl import HRLTrainState
from hclm_jax.env.env import PICK_PLACE, PUSH
from hclm_jax.env.task import Task
from hclm_jax.networks import dlan as dlan_lib
from hclm_jax.training import checkpoints
from hclm_jax.training import seeds as seeds_lib

from hclm_jax.training.hclm_config import (BEST_METRIC, ORACLE, HCLMConfig, clean_task_name,
                                           config_from_checkpoint, evaluation_task, method_name,
                                           saved_results)
from hclm_jax.training.hrl_runtime import Array, _resolve_pick_place, _runtime_for, _Runtime

# -- evaluation ------------------------------------------------------------------------------------

_COUNTS = ("reward", "push", "pick", "fallback", "failed")  # per-episode sums of ``evaluate``


def evaluate(rt: _Runtime, variables: dict, seeds, key: Array | None = None) -> dict:
    """Greedy episodes (both epsilons 0 unless ``exploration`` says otherwise) on ``seeds``,
    ``num_envs`` worlds at a time, each starting the next episode when its own ends
    (``rollout.episode_loop``). Every world acts at every step until done (no ``valid`` mask).
    The n-th batched step of the loop uses the policy key ``fold_in(key, n)`` for all its worlds
    (``rt.policy`` splits it per world): with the greedy epsilons of 0 (the defaults) no action
    reads it, so each episode depends only on its seed; with exploration in evaluation an
    episode's random draws would also depend on when its world started it.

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
    variables = sharding.replicate(variables)  # beside worlds split over the devices
    max_steps = int(rt.env.task.max_steps)
    t0 = time.perf_counter()
    n = len(seeds)
    out = {"success": np.zeros(n, bool), "length": np.zeros(n, np.int64),
           **{k: np.zeros(n) for k in _COUNTS}}
    acc = {k: np.zeros(cfg.num_envs) for k in _COUNTS}  # each world's running episode's sums
    calls = itertools.count()

    def reset(batch):
        reset_keys, _ = rollout.episode_keys(batch)
        return rt.reset(reset_keys), None

    def act(_ctx, state, _t):
        step_key = sharding.replicate(jax.random.fold_in(key, next(calls)))  # beside the worlds
        action, rec = rt.policy(variables, step_key, state, eps_h, eps_p)
        return action, None, rec  # every world acts (the option's refusals are fallbacks)

    def step(state, action, active):
        new, info = rt.step(state, action)
        return rt.select(sharding.shard_worlds(active), new, state), info

    def on_step(state, action, rec, new, info, active):
        h = sharding.to_host({"reward": new.reward, "primitive": action.primitive,
                              "fallback": rec["fallback"], "failed": info["physics_failed"]})
        acc["reward"] += np.where(active, np.nan_to_num(h["reward"]), 0.0)
        acc["push"] += active & (h["primitive"] == PUSH)
        acc["pick"] += active & (h["primitive"] == PICK_PLACE)
        acc["fallback"] += active & h["fallback"]
        acc["failed"] += active & h["failed"]

    def on_end(eps, worlds, state, _invalid):
        final = sharding.to_host({"success": state.success, "steps": state.steps})
        out["success"][eps] = final["success"][worlds]
        out["length"][eps] = final["steps"][worlds]
        for k in _COUNTS:
            out[k][eps] = acc[k][worlds]
            acc[k][worlds] = 0.0

    env_steps = rollout.episode_loop(seeds, cfg.num_envs, max_steps, reset, act, step, on_step,
                                     on_end)
    cat = out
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


_ckpt_tree = checkpoints.run_tree  # what an HCLM checkpoint holds besides the replay


def load_train_state(run_dir, step: int | str = "best") -> tuple[HRLTrainState, HCLMConfig, dict]:
    """(DLAN train state, config, meta) of a run directory's checkpoint ("best", "latest" or an
    epoch number). Raises ``checkpoints.CheckpointError``."""
    root = checkpoints.checkpoint_root(run_dir)
    config = config_from_checkpoint(root)
    mgr = checkpoints.CheckpointManager(root, None, metric=BEST_METRIC)
    tree, meta = mgr.restore(abstract_checkpoint(config), step)
    return tree["train_state"], config, meta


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
    root, saved = saved_results(run_dir, "HCLM", "names the task and the pick&place option")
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
                 n_additional: int | None = None, task_settings=(),
                 batch_size: int | None = None) -> dict:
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
      task_settings: more ``task.KEY=VALUE`` settings (``experiments.evaluate --set``), applied
        after the run's own ``HCLMConfig.task_settings`` and ``n_additional`` (as the CLI's
        ``--set`` comes after ``--n-additional`` for BC options).
      batch_size: worlds stepped at once (default: the run's ``num_envs``; the cpu preset's
        is 1). Greedy episodes depend only on their seeds (``evaluate``), so this sets the
        speed, not the episodes, up to the float rounding of batched network passes.
    Returns:
      ``evaluate``'s dict plus task, method (``method_name``), n_additional, epoch,
      pick_place_option, and the run's labels from its ``results.json`` (trained_on: the run's
      task; preset, scale, pick_place_option_kind, clip_weights_used), so that
      ``experiments.report`` can place the row.
    Raises:
      checkpoints.CheckpointError: no or a corrupt checkpoint, or no results.json.
    """
    task_obj = task_name if isinstance(task_name, Task) else None
    state, config, meta, task_name, policy, option = load_run(
        run_dir, task_obj.name if task_obj is not None else task_name, step)
    # the run's own task settings (e.g. the pile layout), n_additional, the extra ones
    task, task_name, n_cubes, scene_settings = evaluation_task(
        task_obj if task_obj is not None else task_name, config, n_additional, task_settings)
    if batch_size is not None:
        config = dataclasses.replace(config, num_envs=int(batch_size))
    rt = _runtime_for(task, config, policy)
    split_seeds = (seeds_lib.test_seeds if split == "test" else seeds_lib.validation_seeds)(episodes)
    ev = evaluate(rt, state.variables, split_seeds)
    _, saved = saved_results(run_dir, "HCLM")
    labels = {k: saved.get(k) for k in ("preset", "scale", "pick_place_option_kind",
                                        "clip_weights_used")}
    return {"task": task_name, "trained_on": saved["task"], "method": method_name(config, option),
            "task_settings": list(scene_settings),
            "n_additional": n_cubes, "epoch": int(meta["step"]), "pick_place_option": option,
            "batch_size": int(config.num_envs),
            **labels, **ev}
