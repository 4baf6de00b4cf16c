"""HCLM's hierarchical training loop (issue 5 items 4-6; paper sections IV-D to IV-F, V-B; DESIGN 8).

``run_hclm(task_name, config, run_dir, pick_place_policy=None, resume=False)`` trains DLAN (high
level + push option) on batched cluttered envs with the pick&place option frozen, validates after
each epoch, keeps the best checkpoint by validation success, tests it and writes ``results.json``.

The epoch body (one batched env step after another until the run has ended ``(epoch + 1) *
episodes_per_epoch`` episodes: policy, env step, store and update, refill of done worlds) is ``hrl_loop.train_epoch``, a
function of ``hrl_loop.LoopCarry``; this module restores, validates, checkpoints and tests around
it. Every piece is jitted once: one env step, one reset, one policy (epsilons are arguments;
training and evaluation share it), one store-and-update; validation and test run the same
``num_envs`` batch.

Epochs, seeds, checkpoints, resume
----------------------------------
- An epoch ends when the run's ended training episodes reach ``(epoch + 1) *
  episodes_per_epoch`` (``hrl_loop.epoch_quota``: a step that ends several episodes at once
  lends the surplus to the next epoch); worlds in mid-episode carry over into the next epoch. Episode i (over the whole run) is drawn from train seed
  ``seeds.train_seeds(1, i)`` (``rollout.episode_keys``); the policy key of env step t is
  ``fold_in(run_key, t)``.
- After each epoch: greedy validation (both epsilons 0) on ``validation_episodes`` validation
  seeds; metrics (flat dict, ``train/...``, ``eval/...``) to ``RUN_DIR/metrics.jsonl``; an orbax
  checkpoint ``RUN_DIR/checkpoints/step_<epoch>`` of {DLAN train state, epoch, run key, episodes
  started, env steps, updates} (``checkpoints.CheckpointManager``: the latest and the best by
  ``eval/success_rate`` are kept).
- ``resume=True`` restores the latest checkpoint and continues with the next epoch, so a killed
  run loses at most the epoch in progress. While the replay takes at most
  ``EXACT_RESUME_MAX_BYTES`` (``small`` and ``cpu`` presets), the newest checkpoint also holds
  the replay, the worlds in mid-episode and their episode sums (its ``resume`` item), and the
  resumed run continues exactly as the unbroken run would (same metrics and results). A larger
  replay (``default``: 5 GB) is not checkpointed: that resumed run starts with an empty replay
  (no updates until it holds ``min_size`` transitions again), and its worlds start fresh
  episodes (on unused train seeds). ``metrics.jsonl`` is rewound to the checkpoint first
  (``metrics.rewind``), so no record is repeated.
- At the end the best checkpoint is tested on ``test_episodes`` test seeds and
  ``RUN_DIR/results.json`` written.

Ours: DLAN may see the heightmap subsampled by ``obs_stride`` (the ``small`` preset uses 4, i.e.
80 x 40 pixels, so that 12 rotated DLAN passes fit a 2-core CPU); a DLAN pixel (r, c) is the
heightmap pixel (r s + s // 2, c s + s // 2). ``default`` uses stride 1 (the paper's resolution).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from pathlib import Path
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import sharding
from hclm_jax.algorithms import hrl
from hclm_jax.algorithms.hrl import HRLTrainState
from hclm_jax.env.task import Task
from hclm_jax.training import checkpoints, curves, hrl_loop, metrics as metrics_lib, presets
from hclm_jax.training import seeds as seeds_lib

# The pieces live in hclm_config (settings, presets, methods), hrl_runtime (the jitted pieces
# and the runtime) and hrl_eval (evaluation, checkpoints, finished runs); this module holds the
# loop and the pipeline, and re-exports the rest so that ``hrl_train.NAME`` works for each.
from hclm_jax.training.hclm_config import (ABLATIONS, as_method, BEST_METRIC, clean_task_name,
                                           config_from_checkpoint, CPU_EPISODES_PER_EPOCH,
                                           CPU_EPOCHS, CPU_LEARNING_RATE, CPU_OBS_STRIDE,
                                           HCLMConfig, HRL_METHODS, method_name, task_config,
                                           with_settings,
                                           OPTION_METHOD, OPTION_NETWORKS, ORACLE,
                                           preset_config, RESULTS_FILE, task_object, with_hrl)
from hclm_jax.training.hrl_runtime import (_episode_keys, _resolve_pick_place, _runtime_for,
                                           check_option_checkpoint, FreshWorlds, can_update, dlan_to_env_pixel,
                                           dlan_view, make_buffer, PickPlacePolicy, policy_step,
                                           sampled_update, static_train_config, store,
                                           store_and_update, to_batch, transition_spec,
                                           valued_option, ValuedPickPlacePolicy)
from hclm_jax.training.hrl_eval import (_ckpt_tree, _eval_metrics, _example_obs,
                                        abstract_checkpoint, evaluate, evaluate_run,
                                        is_hclm_checkpoint, load_run, load_train_state)

Array = jax.Array
log = logging.getLogger(__name__)
__all__ = [  # re-exported and own names
    "ABLATIONS", "BEST_METRIC", "CPU_EPISODES_PER_EPOCH", "CPU_EPOCHS", "CPU_LEARNING_RATE",
    "CPU_OBS_STRIDE", "EXACT_RESUME_MAX_BYTES", "FreshWorlds", "HCLMConfig", "HRL_METHODS",
    "OPTION_METHOD", "OPTION_NETWORKS", "ORACLE", "check_option_checkpoint",
    "PickPlacePolicy", "RESULTS_FILE", "ValuedPickPlacePolicy", "_runtime_for",
    "abstract_checkpoint", "as_method", "can_update", "clean_task_name", "config_from_checkpoint",
    "dlan_to_env_pixel", "dlan_view", "evaluate", "evaluate_run", "is_hclm_checkpoint", "load_run",
    "load_train_state", "make_buffer", "method_name", "policy_step", "preset_config", "run_hclm",
    "run_pipeline", "sampled_update", "static_train_config", "store", "store_and_update",
    "task_config", "to_batch", "transition_spec", "valued_option", "with_hrl", "with_settings"]


# -- the loop --------------------------------------------------------------------------------------

# A checkpoint holds the replay, the worlds in training and their episode sums (its ``resume``
# item, at the newest epoch only) while the replay takes at most this many bytes, so that a
# resumed run continues exactly as the unbroken run would: the ``small`` preset's replay takes
# 2 MB, ``cpu``'s 64 MB; ``default``'s 5 GB (10k transitions at 320 x 160) is not written.
EXACT_RESUME_MAX_BYTES = 2**30


def _tree_bytes(tree) -> int:
    return sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize
               for x in jax.tree_util.tree_leaves(tree))


def _resume_target(rt, num_envs: int) -> dict:
    """Shapes and dtypes of a checkpoint's ``resume`` item (restore target): the replay state,
    the ``num_envs`` worlds in training (info-free ``EnvState``) and their episode sums."""
    keys, _ = _episode_keys(0, num_envs)
    return {"worlds": jax.eval_shape(rt.reset, keys), "replay": jax.eval_shape(rt.buffer.init),
            "episode_sums": {k: jax.ShapeDtypeStruct((num_envs,), np.float64)
                             for k in hrl_loop.EPISODE_SUMS}}





def _start(mgr, rt, config: HCLMConfig, latest, init_variables, exact_resume: bool):
    """(carry, run key, epoch, resumed-from epoch or None) of a run: restored from ``mgr``'s
    latest checkpoint (with its replay and worlds where it holds them), else fresh (DLAN
    initialised from ``PRNGKey(config.seed)``, an empty replay, no worlds yet)."""
    hc, b = config.hrl, config.num_envs
    resumed_from = None
    replay_state = state = None  # the replay and the worlds in training (None: fresh ones)
    ep = {}  # per-world sums of the running episodes (``hrl_loop.EPISODE_SUMS``)
    if latest is not None:
        tree, _ = mgr.restore(abstract_checkpoint(config), "latest")
        (train_state, epoch, run_key, episodes_started, env_steps,
         updates) = checkpoints.unpack_run_tree(tree)
        resumed_from = epoch
        if epoch < hc.epochs and mgr.has_resume("latest"):
            carried = mgr.restore_resume(_resume_target(rt, b), "latest")
            replay_state = jax.tree_util.tree_map(jnp.asarray, carried["replay"])
            state = jax.tree_util.tree_map(jnp.asarray, carried["worlds"])
            ep = {k: np.asarray(v) for k, v in carried["episode_sums"].items()}
            metrics_lib.status(f"HCLM: resuming after epoch {epoch} with its replay "
                               f"({int(replay_state.size)} transitions) and its {b} worlds")
        elif epoch < hc.epochs:
            metrics_lib.status(f"HCLM: epoch {epoch}'s checkpoint holds no replay (larger than "
                               f"{EXACT_RESUME_MAX_BYTES / 2**30:.0f} GiB, or an older run): "
                               "continuing with an empty replay and fresh worlds")
    else:
        run_key = jax.random.PRNGKey(config.seed)
        train_state = hrl.init_train_state(jax.random.fold_in(run_key, 0), config.train,
                                           _example_obs(config), variables=init_variables)
        epoch = episodes_started = env_steps = updates = 0
    if replay_state is None:
        replay_state = rt.buffer.init()
    carry = hrl_loop.LoopCarry(train_state, replay_state, state, ep, episodes_started,
                               env_steps, updates)
    return carry, run_key, epoch, resumed_from


def _validate_and_save(rt, config: HCLMConfig, mgr, writer, run_dir: Path,
                       carry: hrl_loop.LoopCarry, epoch: int, train_record: dict, run_key,
                       val_seeds, exact_resume: bool, title: str) -> dict:
    """After training epoch ``epoch`` (1-based): greedy validation on ``val_seeds``, the epoch's
    record to ``metrics.jsonl``, its checkpoint (with the resume item when ``exact_resume``) and
    the learning curve. Returns the validation's ``evaluate`` dict."""
    hc = config.hrl
    record = {"epoch": epoch, **train_record}
    log.info("epoch %d trained in %.1f s (%d env steps, %d updates)", epoch,
             record["train/wall_s"], record["train/env_steps"], record["train/updates"])
    metrics_lib.status(hrl_loop.status_line(epoch, hc.epochs, record, len(val_seeds)))
    ev = evaluate(rt, carry.train_state.variables, val_seeds, jax.random.fold_in(run_key, 3))
    log.info("epoch %d validated: success %.2f in %.1f s", epoch, ev["success_rate"],
             ev["wall_s"])
    metrics_lib.status(
        f"HCLM epoch {epoch}: validation success {ev['success_rate']:.2f}, length "
        f"{ev['mean_episode_length']:.2f}, pushes {ev['push_count']:.2f}, pick&places "
        f"{ev['pick_place_count']:.2f} ({ev['wall_s']:.0f} s)")
    record.update(_eval_metrics("eval", ev))
    # The record before the checkpoint: a run killed between the two redoes this epoch
    # when resumed, and ``metrics_lib.rewind`` drops the record first.
    writer.write(epoch, record)
    resume_item = {"worlds": carry.worlds, "replay": carry.replay,
                   "episode_sums": carry.episode_sums}
    mgr.save(epoch, _ckpt_tree(carry.train_state, epoch, run_key, carry.episodes_started,
                               carry.env_steps, carry.updates),
             {k: v for k, v in record.items() if k.startswith("eval/")},
             resume=resume_item if exact_resume else None)
    curves.write_learning_curve(run_dir, title)
    return ev


def run_hclm(task_name: str | Task, config: HCLMConfig, run_dir: str | os.PathLike,
             pick_place_policy: PickPlacePolicy | str | None = None, resume: bool = False, *,
             init_variables: dict | None = None,
             epoch_callback: Callable[[int, HRLTrainState], None] | None = None,
             validation_seeds=None, test_seeds=None) -> dict:
    """Train HCLM on ``task_name`` (a cluttered task) and test the best checkpoint.

    Args:
      task_name: ``hclm_jax.env.tasks.names()`` entry (normally ``cluttered-...``), or a
        ``Task`` object (tests). A name is built with ``config.task_settings`` (``task_config``);
        a Task object with task settings is refused (ValueError).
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
    if config.seeds:
        from hclm_jax.training import hrl_seeds

        if epoch_callback is not None:
            raise ValueError("epoch_callback applies to one-seed runs (HCLMConfig.seeds is set)")
        return hrl_seeds.run_hclm_seeds(task_name, config, run_dir, pick_place_policy, resume,
                                        init_variables=init_variables,
                                        validation_seeds=validation_seeds, test_seeds=test_seeds)
    t_start = time.perf_counter()
    task_obj, task_name = task_object(task_name, config)
    run_dir = Path(run_dir)
    results_path = checkpoints.results_path(run_dir, resume, RESULTS_FILE)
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
    b = config.num_envs
    replay_bytes = _tree_bytes(jax.eval_shape(rt.buffer.init))
    exact_resume = replay_bytes <= EXACT_RESUME_MAX_BYTES
    carry, run_key, epoch, resumed_from = _start(mgr, rt, config, latest, init_variables,
                                                  exact_resume)
    val_seeds = (seeds_lib.validation_seeds(hc.validation_episodes) if validation_seeds is None
                 else np.asarray(validation_seeds, np.int64))
    tst_seeds = (seeds_lib.test_seeds(hc.test_episodes) if test_seeds is None
                 else np.asarray(test_seeds, np.int64))
    metrics_lib.rewind(run_dir, epoch)  # records a killed run wrote after its checkpoint
    writer = metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir))
    k_act, k_upd = jax.random.fold_in(run_key, 1), jax.random.fold_in(run_key, 2)
    # Worlds split over the local devices, the rest one copy per device (hclm_jax.sharding).
    train_state, replay_state = sharding.replicate((carry.train_state, carry.replay))
    carry = dataclasses.replace(carry, train_state=train_state, replay=replay_state,
                                worlds=None if carry.worlds is None
                                else sharding.shard_worlds(carry.worlds))
    bar = metrics_lib.progress_bar(hc.epochs * hc.episodes_per_epoch,
                                   epoch * hc.episodes_per_epoch, "HCLM episodes", config.progress)
    stopped_by_time_budget = False
    fresh = FreshWorlds(rt.reset, b, rt.select)  # reset states of the next episodes, b at a time
    metrics_lib.status(f"HCLM on {task_name}: epochs {epoch + 1}..{hc.epochs} of "
                       f"{hc.episodes_per_epoch} episodes, {b} worlds, option: {option_name}; "
                       "compiling the env step, DLAN's policy and update")
    first_epoch = epoch

    def first_step():
        log.info("first batched step done (compiles included) at %.1f s",
                 time.perf_counter() - t_start)
        metrics_lib.status(f"HCLM: first batched env step and update done (compiled) after "
                           f"{time.perf_counter() - t_start:.0f} s")

    while epoch < hc.epochs:
        if epoch_callback is not None:  # a host copy: the device state is donated to updates
            epoch_callback(epoch, jax.device_get(carry.train_state))
        carry, train_record = hrl_loop.train_epoch(
            rt, config, carry, epoch, k_act, k_upd, fresh, bar,
            on_first_step=first_step if epoch == first_epoch else None)
        epoch += 1
        ev = _validate_and_save(rt, config, mgr, writer, run_dir, carry, epoch, train_record,
                                run_key, val_seeds, exact_resume,
                                f"{method_name(config, option_name)} on {task_name} "
                                f"({config.preset} preset)")
        bar.set_postfix(val_success=f"{ev['success_rate']:.2f}")
        if config.time_budget_s > 0 and time.perf_counter() - t_start > config.time_budget_s:
            stopped_by_time_budget = epoch < hc.epochs
            break
    bar.close()
    results = _test_best(rt, config, mgr, writer, run_key, carry, epoch, task_name, option_name,
                         val_seeds, tst_seeds, resumed_from, stopped_by_time_budget)
    pp_only = None
    if config.compare_pick_place_only and len(tst_seeds):
        pp_only = pick_place_only(rt, tst_seeds)
        results.update(pp_only_fields(pp_only))
        writer.write(epoch, metrics_lib.flatten("test_pick_place_only", {
            k: pp_only[k] for k in ("success_rate", "mean_episode_length")}))
    return _write_results(results, config, run_dir, results_path, writer, t_start, pp_only)


def _test_best(rt, config: HCLMConfig, mgr, writer, run_key, carry: hrl_loop.LoopCarry,
               epoch: int, task_name: str, option_name: str, val_seeds, tst_seeds, resumed_from,
               stopped_by_time_budget: bool) -> dict:
    """Test ``mgr``'s best checkpoint on ``tst_seeds`` (its metrics to ``writer``) and return the
    run's results dict (no Pick&Place-only, summary or timing yet: ``_write_results``)."""
    from hclm_jax import runtime as runtime_lib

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
    return {
        "task": task_name, "method": method_name(config, option_name),
        "task_settings": list(config.task_settings),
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
        "train_seeds": {"first": 0, "count": int(carry.episodes_started),
                        "rule": "seeds.train_seeds(count): even seeds 0, 2, ..."},
        "best_epoch": int(best), "best_validation_success_rate":
            meta.get("metrics", {}).get(BEST_METRIC),
        "epochs": int(epoch), "stopped_by_time_budget": stopped_by_time_budget,
        "env_steps": int(carry.env_steps) * config.num_envs, "updates": int(carry.updates),
        "resumed_from_epoch": resumed_from,
        "clip_weights_used": bool(ts_cfg.use_clip),
        "clip_weights": ts_cfg.clip_weights if ts_cfg.use_clip else None,
        "pick_place_option": option_name,
        "obs_stride": config.obs_stride,
        "device": runtime_lib.device_description(),
        "config": checkpoints.to_jsonable(config),
    }


def pick_place_only(rt, tst_seeds) -> dict:
    """The frozen option alone (Pick&Place-only, paper Table II) on ``tst_seeds``:
    {"success_rate", "mean_episode_length", "success" (per episode)}."""
    from hclm_jax.training import rollout

    metrics_lib.status(f"running the pick&place option alone (Pick&Place-only) on the same "
                       f"{len(tst_seeds)} test episodes")
    out = rollout.run_episodes(rt.env, rt.pick_place_policy, tst_seeds, rt.config.num_envs)
    return {"success_rate": float(np.mean(out.success)),
            "mean_episode_length": float(np.mean(out.length)),
            "success": [bool(x) for x in out.success]}


def pp_only_fields(pp_only: dict) -> dict:
    """``results.json``'s ``pick_place_only_*`` fields of ``pick_place_only``'s dict."""
    return {"pick_place_only_success_rate": pp_only["success_rate"],
            "pick_place_only_mean_episode_length": pp_only["mean_episode_length"],
            "pick_place_only_success": pp_only["success"]}


def _write_results(results: dict, config: HCLMConfig, run_dir: Path, results_path: Path,
                   writer, t_start: float, pp_only: dict | None) -> dict:
    """Add the summary sentence, the no-CLIP note and the timing to ``results``, write it to
    ``results_path`` and redraw the learning curve. Returns ``results``."""
    n, option_name, task_name = (results["test_episodes"], results["pick_place_option"],
                                 results["task"])
    results["summary"] = (
        f"{results['method']} ({config.preset} preset, option: {option_name}) "
        + ("was not tested" if not n else  # --test-episodes 0: the rates are NaN
           f"solved {round(results['test_success_rate'] * n)} of {n} {task_name} test episodes "
           f"(mean length {results['test_mean_episode_length']:.2f}, "
           f"{results['test_push_count']:.2f} pushes per episode)")
        + ("" if pp_only is None else
           f"; the option alone (Pick&Place-only) solved {round(pp_only['success_rate'] * n)} "
           f"of the same {n} (mean length {pp_only['mean_episode_length']:.2f})") + ".")
    if not config.train.dlan.two_stream.use_clip:
        results["note"] = ("no CLIP weights: DLAN's RGB stream is the lighter encoder trained from "
                           "scratch (TwoStreamConfig.use_clip=False), not CLIP RN50")
    results.update(metrics_lib.timing_fields(time.perf_counter() - t_start, writer.wall_time()))
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoints.write_json(results_path, results)
    curves.write_learning_curve(run_dir, f"{results['method']} on {task_name} "
                                         f"({config.preset} preset)")
    return results


def run_pipeline(task_name: str, preset: str = "default", run_dir: str | os.PathLike | None = None,
                 data_dir: str | os.PathLike = "data/demos", clip_weights: str | None = None,
                 resume: bool = False, progress: bool = True,
                 pick_place_checkpoint: str | None = None,
                 bc_run_dir: str | os.PathLike | None = None,
                 bc_time_budget_s: float | None = None, method: str = "hclm",
                 settings: Sequence[str] = (), **overrides) -> dict:
    """Demos (if missing) -> BC option of the clean task (if missing) -> HCLM (or another
    method of ``HRL_METHODS``, ``as_method``) -> test.

    The option is a BC run of ``OPTION_METHOD[method]``: two-stream for ``hclm`` and
    ``romannet-demo-two-stream``, RoManNet-demo's GR-ConvNets (``romannet_bc_train``) for
    ``romannet-demo``.

    Args:
      task_name: cluttered task, e.g. ``cluttered-block-insertion``.
      preset: ``small``, ``cpu`` or ``default``, used for both the BC run and HCLM.
      run_dir: HCLM run directory (default ``runs/<task>-hclm``).
      data_dir: where demo datasets live (``bc_train.default_dataset_path``).
      clip_weights: CLIP RN50 .npz for the BC option and DLAN (None: lighter RGB encoder).
      resume: continue a killed HCLM run (a BC run without results is always resumed).
      pick_place_checkpoint: an existing BC run to use (checked by
        ``hrl_runtime.check_option_checkpoint``); default ``bc_run_dir``, trained first when it
        has no ``results.json``.
      bc_run_dir: default ``runs/<clean task>-<OPTION_METHOD[method]>`` (``experiments.train``'s
        BC default).
      bc_time_budget_s: ``TrainConfig.time_budget_s`` of the BC run, if one is trained.
      settings: dotted ``KEY=VALUE`` overrides of the HCLM config (``hclm_jax.overrides``,
        ``experiments.train --set``), applied last; ``task.*`` ones go to
        ``HCLMConfig.task_settings`` (``with_settings``).
      overrides: ``num_envs``, ``seed``, ``seeds``, ``time_budget_s`` (HCLMConfig) and ``epochs``, ``episodes_per_epoch``,
        ``validation_episodes``, ``test_episodes``, ``use_tsus``, ``use_seq``, ``high_level``,
        ``learning_rate`` (HRLConfig; the last three select the ablations of ``ABLATIONS``); None values are
        ignored.
    """
    from hclm_jax.training import bc_train, romannet_bc_train

    clean = clean_task_name(task_name)
    if method not in HRL_METHODS:
        raise ValueError(f"unknown HRL method {method!r}; valid: {', '.join(HRL_METHODS)}")
    option_method = OPTION_METHOD[method]
    if pick_place_checkpoint is None:
        bc_dir = Path(bc_run_dir or f"runs/{clean}-{option_method}")
        if not (bc_dir / RESULTS_FILE).exists():
            if option_method == romannet_bc_train.METHOD:
                bc_cfg = romannet_bc_train.preset_config(preset, clean,
                                                         time_budget_s=bc_time_budget_s)
                run_bc = romannet_bc_train.run_experiment
            else:
                bc_cfg = bc_train.preset_config(preset, clean, option_method, clip_weights,
                                                time_budget_s=bc_time_budget_s)
                run_bc = bc_train.run_experiment
            dataset = bc_train.default_dataset_path(data_dir, clean, bc_cfg.n_demos)
            run_bc(bc_cfg, bc_dir, dataset, resume=(bc_dir / "checkpoints").exists(),
                   progress=progress)
        pick_place_checkpoint = str(bc_dir)
    top = {k: overrides.pop(k) for k in ("num_envs", "seed", "seeds", "time_budget_s")
           if k in overrides}
    hrl_kw = {k: overrides.pop(k) for k in ("epochs", "episodes_per_epoch", "validation_episodes",
                                            "test_episodes", "use_tsus", "use_seq",
                                            "high_level", "learning_rate")
              if k in overrides}
    if overrides:
        raise ValueError(f"unknown overrides {sorted(overrides)}")
    cfg = preset_config(preset, pick_place_checkpoint, clip_weights, task_name,
                        progress=progress, **top)
    cfg = with_settings(as_method(with_hrl(cfg, **hrl_kw), method), settings, task_name)
    return run_hclm(task_name, cfg, run_dir or f"runs/{task_name}-{method}", resume=resume)
