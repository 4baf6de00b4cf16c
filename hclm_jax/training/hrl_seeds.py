"""Several seeds of one HCLM run, trained together (issue 16 item 2; ``HCLMConfig.seeds``).

``run_hclm_seeds(task, config, run_dir, ...)`` trains the seeds S of ``config.seeds`` in one
process. Each seed is the one-seed run ``hrl_train.run_hclm`` would make with ``seed=S``: its own
DLAN initialisation (``PRNGKey(S)``), optimizer state, prioritized replay, worlds and exploration
and replay keys; every seed draws the same train episodes in the same order (episode seeds do not
depend on the run's seed). What is shared is the work:

- the seeds' train states and replays are stacked along a leading seed axis [S, ...]; one
  ``jit(vmap(policy_step))`` acts for every seed's worlds, one batched env step steps all S x B
  worlds (flattened to S*B, the env's own batched program), one ``jit(vmap(store))`` and
  ``updates_per_step * num_envs`` calls of one ``jit(vmap(sampled_update))`` per env step update
  every seed;
- a seed that has ended its epoch's episodes (``hrl_loop.epoch_quota``) waits (its worlds,
  replay and parameters are kept by a mask, ``SeedPrograms``) until every seed has, so that
  the epoch boundaries, epsilon / beta schedules and TSUS stages are each seed's own, as in its
  one-seed run;
- validation, checkpoints, the test of the best epoch and ``results.json`` are per seed, in
  ``RUN_DIR/seed_S`` (``seed_dir``) with the one-seed layout (``experiments.evaluate`` or
  ``--option-checkpoint`` take such a directory); ``RUN_DIR/results.json`` holds the mean over
  seeds under the one-seed names, the standard deviation (ddof 0) as ``*_std``, ``seeds`` and
  ``per_seed``. The Pick&Place-only comparison does not depend on the seed and runs once.

Equal to the one-seed runs up to float rounding: the vmapped programs and the S*B-world env step
are other XLA programs than the one-seed ones (docs/design-notes.md "Determinism in batches";
``tests/test_hrl_seeds.py`` compares a 2-seed run with its two one-seed runs).

``resume=True`` restores each seed's latest checkpoint. A run killed while saving may leave one
seed an epoch ahead: the seeds behind train that epoch alone (the others masked) first.
The seed axis is not split over devices: a several-seed run keeps its arrays on the default device.

Cost (docs/results.md, session 21): on XLA:CPU two vmapped seeds took about 3x the time per
seed of a one-seed run (the vmapped update 1.9x, the env step of 2 worlds 1.8x, and acting 3.7x:
under ``vmap`` the ``lax.cond`` of ``hrl.map_needed`` becomes a select, so every world runs the
push maps and the option whether it uses them or not). The seed axis is for accelerators, where
one seed leaves the device idle; that is not measured yet.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax.algorithms import exploration
from hclm_jax.algorithms.hrl_config import updates_at
from hclm_jax.training import checkpoints, hclm_config, hrl_loop, hrl_train, interrupts
from hclm_jax.training import metrics as metrics_lib
from hclm_jax.training import rollout
from hclm_jax.training import seeds as seeds_lib
from hclm_jax.training.hclm_config import BEST_METRIC, RESULTS_FILE, HCLMConfig, method_name
from hclm_jax.training.hrl_runtime import (FreshWorlds, can_update, policy_step, sampled_update,
                                           static_train_config, store)

# Per-seed fields of results.json averaged over the seeds of a several-seed run.
MEAN_FIELDS = ("test_success_rate", "test_mean_episode_length", "test_mean_reward",
               "test_push_count", "test_pick_place_count")
# Fields of one seed's results.json that describe that seed only (kept in ``per_seed``).
PER_SEED_ONLY = ("test_success", "test_length", "train_seeds", "best_epoch",
                 "best_validation_success_rate", "env_steps", "updates", "resumed_from_epoch",
                 "summary", "part_of") + tuple(metrics_lib.TIMING_FIELDS) + ("timings",)


def seed_dir(run_dir, seed: int) -> Path:
    """Seed ``seed``'s run directory inside a several-seed run's ``run_dir``."""
    return Path(run_dir) / f"seed_{int(seed)}"


def seed_run_dirs(run_dir) -> list[tuple[int, Path]]:
    """[(seed, directory)] of a several-seed HCLM run (its ``seed_S`` directories that hold
    checkpoints), in seed order; [] for any other directory."""
    root = Path(run_dir)
    if not root.is_dir() or (root / "checkpoints").exists():
        return []
    out = []
    for d in root.glob("seed_*"):
        if d.name[5:].isdigit() and (d / "checkpoints").is_dir():
            out.append((int(d.name[5:]), d))
    return sorted(out)


def evaluate_seeds(run_dir, task_name=None, episodes: int = 100, step="best", split="test",
                   n_additional=None, task_settings=(), batch_size=None) -> dict:
    """``hrl_eval.evaluate_run`` of every seed of a several-seed run on the same episodes:
    the seed 0 dict's fields, with ``success_rate``, ``mean_episode_length``,
    ``push_count`` and ``pick_place_count`` the mean over seeds, ``*_std`` (ddof 0),
    ``seeds``, ``per_seed`` (each seed's rate, length and epoch) and ``epoch`` the seeds'
    epochs. Raises ``checkpoints.CheckpointError`` if ``run_dir`` holds no seed runs."""
    runs = seed_run_dirs(run_dir)
    if not runs:
        raise checkpoints.CheckpointError(f"{run_dir} holds no seed_S run directories")
    outs = [hrl_train.evaluate_run(d, task_name, episodes, step, split, n_additional,
                                   task_settings=task_settings, batch_size=batch_size)
            for _, d in runs]
    out = {k: v for k, v in outs[0].items() if k not in ("success", "length")}
    for name in ("success_rate", "mean_episode_length", "push_count", "pick_place_count"):
        values = [o[name] for o in outs]
        out[name], out[f"{name}_std"] = float(np.mean(values)), float(np.std(values))
    out["seeds"] = [s for s, _ in runs]
    out["epoch"] = [o["epoch"] for o in outs]
    out["per_seed"] = [{"seed": s, "success_rate": o["success_rate"],
                        "mean_episode_length": o["mean_episode_length"], "epoch": o["epoch"]}
                       for (s, _), o in zip(runs, outs)]
    return out


def seed_config(config: HCLMConfig, seed: int) -> HCLMConfig:
    """The one-seed config of seed ``seed`` of ``config`` (the Pick&Place-only comparison runs
    once for the whole run, so not per seed)."""
    return dataclasses.replace(config, seed=int(seed), seeds=(), compare_pick_place_only=False)


def _stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def _masked(mask, new, old):
    """``new`` where ``mask`` [S] else ``old`` (leading seed axis)."""
    return rollout.select_worlds(mask, new, old)


def _store(buffer, replay, items, failed, active):
    return _masked(active, jax.vmap(functools.partial(store, buffer))(replay, items, failed),
                   replay)


def _update(train, buffer, train_state, replay, keys, epoch, beta, mask):
    new_ts, new_rs, m = jax.vmap(functools.partial(sampled_update, train, buffer))(
        train_state, replay, keys, epoch, beta)
    return _masked(mask, new_ts, train_state), _masked(mask, new_rs, replay), m


class SeedPrograms:
    """The jitted, seed-vmapped pieces of a several-seed run over the one-seed runtime ``rt``
    (``hrl_runtime._Runtime``; its env, option, replay layout and view are shared by the seeds)."""

    def __init__(self, rt, n_seeds: int):
        config = rt.config
        train = static_train_config(config)
        self.rt, self.n = rt, n_seeds
        self.updates_per_step, self.num_envs = config.hrl.updates_per_step, config.num_envs
        policy = functools.partial(policy_step, train, config.obs_stride, rt.pick_place_policy,
                                   rt.valued_option)
        # (variables [S], keys [S, 2], worlds [S, B], epsilon_high [], epsilon_push [S])
        self.policy = jax.jit(jax.vmap(policy, in_axes=(0, 0, 0, None, 0)))
        self.store = jax.jit(functools.partial(_store, rt.buffer), donate_argnums=(0,))
        self.can_update = jax.jit(jax.vmap(functools.partial(can_update, rt.buffer)))
        self.update = jax.jit(functools.partial(_update, train, rt.buffer), donate_argnums=(0, 1))
        self.fold = jax.jit(jax.vmap(jax.random.fold_in))  # keys [S, 2], data [S] -> [S, 2]
        self.flat = jax.jit(lambda t: jax.tree.map(  # [S, B, ...] -> [S*B, ...]
            lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), t))
        self.unflat = jax.jit(lambda t: jax.tree.map(  # [S*B, ...] -> [S, B, ...]
            lambda x: x.reshape((n_seeds, x.shape[0] // n_seeds) + x.shape[1:]), t))
        self.select = jax.jit(_masked)
        self.take = jax.jit(lambda t, i: jax.tree.map(lambda x: x[i], t))
        self.put = jax.jit(lambda t, i, one: jax.tree.map(lambda x, y: x.at[i].set(y), t, one),
                           donate_argnums=(0,))

    def step(self, worlds, action, active):
        """The env step of every seed's worlds [S, B] as one batch of S*B; seeds not
        ``active`` [S] keep their worlds. Returns (worlds [S, B], info [S, B])."""
        new, info = self.rt.step(self.flat(worlds), self.flat(action))
        new, info = self.unflat((new, info))
        return self.select(active, new, worlds), info

    def store_and_update(self, train_state, replay, keys, items, failed, epochs, betas, active,
                         env_steps):
        """``hrl_runtime.store_and_update`` for every ``active`` seed: store, then each seed's
        ``hrl_config.updates_at(env_steps[s])`` masked updates where its replay can be
        sampled. Returns (train_state, replay, metric sums [S] per name, updates done per seed
        (numpy [S]))."""
        replay = self.store(replay, items, failed, active)
        n_seed = np.asarray([updates_at(t, self.updates_per_step, self.num_envs)
                             for t in np.asarray(env_steps)], np.int64)
        can = np.asarray(self.can_update(replay)) & active & (n_seed > 0)
        sums = {k: np.zeros(self.n) for k in hrl_loop._UPDATE_METRICS}
        if not can.any():
            return train_state, replay, sums, np.zeros(self.n, np.int64)
        total = None
        for i in range(int(n_seed[can].max())):
            now = jnp.asarray(can & (n_seed > i))
            k_i = self.fold(keys, jnp.full((self.n,), i, jnp.uint32))
            train_state, replay, m = self.update(train_state, replay, k_i, epochs, betas, now)
            m = jax.tree.map(lambda v: jnp.where(now, v, 0), m)  # masked seeds' do not count
            total = m if total is None else jax.tree.map(jnp.add, total, m)
        for k, v in jax.device_get(total).items():
            sums[k] = np.where(can, np.asarray(v, np.float64), 0.0)
        return train_state, replay, sums, np.where(can, n_seed, 0)


def train_epoch_seeds(sp: SeedPrograms, config: HCLMConfig, carries: Sequence, epochs: Sequence,
                      active: np.ndarray, k_act, k_upd, fresh: Sequence[FreshWorlds], bar,
                      on_first_step=None) -> tuple[list, list]:
    """One training epoch of every ``active`` seed (``hrl_loop.train_epoch`` per seed, all
    seeds stepped together; the others keep their state).

    Args:
      sp: the run's ``SeedPrograms``.
      carries: S ``hrl_loop.LoopCarry`` (donated, as in ``train_epoch``).
      epochs: each seed's 0-based epoch (TSUS, epsilon and beta schedules).
      active: [S] bool, the seeds that train this epoch.
      k_act, k_upd: [S, 2] the seeds' policy and update keys.
      fresh: each seed's ``FreshWorlds``.
    Returns:
      (carries, records): the new carries, and each active seed's ``train/...`` record (None for
      the others).
    """
    n, b, hc = sp.n, config.num_envs, config.hrl
    eps_high = jnp.float32(exploration.high_level_epsilon(hc.exploration, training=True))
    t0 = time.perf_counter()
    tallies = [hrl_loop.EpochTally(c.episode_sums, b) for c in carries]
    started = [c.episodes_started for c in carries]
    quotas = [hrl_loop.epoch_quota(config, epochs[s], started[s]) for s in range(n)]
    env_steps = np.array([c.env_steps for c in carries], np.int64)
    no_worlds = [c.worlds is None for c in carries]
    worlds = list(c.worlds for c in carries)
    for s in range(n):
        if worlds[s] is None and active[s]:
            worlds[s] = fresh[s].fill(np.ones(b, bool), None, started[s])
            started[s] += b
            tallies[s].ep = {k: np.zeros(b) for k in hrl_loop.EPISODE_SUMS}
    stand_in = next(w for w in worlds if w is not None)  # worlds of a seed that waits
    state = _stack([w if w is not None else stand_in for w in worlds])
    train_state = _stack([c.train_state for c in carries])
    replay = _stack([c.replay for c in carries])
    epochs_arr = jnp.asarray(np.asarray(epochs, np.int32))
    wall = np.zeros(n)
    last = [(None, None)] * n
    running = np.asarray(active, bool) & np.array(
        [t.episodes < q for t, (q, _) in zip(tallies, quotas)])
    first = True
    while running.any():
        interrupts.check()
        sched = [hrl_loop.schedules(config, epochs[s], quotas[s][1] + tallies[s].episodes)
                 for s in range(n)]
        for s in np.nonzero(running)[0]:
            last[s] = sched[s]
        eps_push = jnp.asarray([e for e, _ in sched], jnp.float32)
        betas = jnp.asarray([x for _, x in sched], jnp.float32)
        steps_arr = jnp.asarray(env_steps.astype(np.uint32))
        action, rec = sp.policy(train_state.variables, sp.fold(k_act, steps_arr), state,
                                eps_high, eps_push)
        mask = jnp.asarray(running)
        new, info = sp.step(state, action, mask)
        items, failed = hrl_loop.transition_items(sp.rt.view, rec, new, info)
        train_state, replay, sums, n_upd = sp.store_and_update(
            train_state, replay, sp.fold(k_upd, steps_arr), items, failed, epochs_arr, betas,
            running, env_steps)
        if first and on_first_step is not None:
            on_first_step()
        first = False
        h = jax.device_get({"primitive": action.primitive, "failed": failed, "done": new.done,
                            "reward": new.reward, "success": new.success, "steps": new.steps,
                            "clipped": info["action_clipped"], "is_random": rec["is_random_push"],
                            "fallback": rec["fallback"]})
        for s in np.nonzero(running)[0]:
            tallies[s].add_updates(int(n_upd[s]), {k: v[s] for k, v in sums.items()})
            env_steps[s] += 1
            done = tallies[s].step({k: v[s] for k, v in h.items()})
            if done.any():
                bar.update(int(done.sum()))
                filled = fresh[s].fill(done, sp.take(new, s), started[s])
                new = sp.put(new, s, filled)
                started[s] += int(done.sum())
            if tallies[s].episodes >= quotas[s][0]:
                running[s] = False
                wall[s] = time.perf_counter() - t0
        state = new
    sizes = np.asarray(replay.size)
    out, records = [], []
    for s, c in enumerate(carries):
        trained = bool(active[s])
        out.append(hrl_loop.LoopCarry(
            train_state=sp.take(train_state, s), replay=sp.take(replay, s),
            worlds=None if no_worlds[s] and not trained else sp.take(state, s),
            episode_sums=tallies[s].ep if trained else c.episode_sums,
            episodes_started=started[s], env_steps=int(env_steps[s]),
            updates=c.updates + tallies[s].n_upd))
        records.append(tallies[s].record(wall[s], c.updates, int(sizes[s]), *last[s])
                       if trained else None)
    return out, records


def run_hclm_seeds(task_name, config: HCLMConfig, run_dir, pick_place_policy=None,
                   resume: bool = False, *, init_variables: Sequence[dict] | None = None,
                   validation_seeds=None, test_seeds=None) -> dict:
    """Train the seeds of ``config.seeds`` together (module docstring) and test each seed's
    best checkpoint. Arguments as ``hrl_train.run_hclm`` (``init_variables``: one DLAN variable
    dict per seed, or None). Returns the dict written to ``RUN_DIR/results.json``."""
    t_start = time.perf_counter()
    seeds = config.run_seeds
    if len(seeds) < 2:
        raise ValueError(f"run_hclm_seeds trains two or more seeds (HCLMConfig.seeds); got "
                         f"{seeds}: use hrl_train.run_hclm for one")
    if init_variables is not None and len(init_variables) != len(seeds):
        raise ValueError(f"{len(init_variables)} init_variables for {len(seeds)} seeds")
    if jax.process_count() > 1:  # the seed axis is not laid over the processes' devices
        raise ValueError(f"several seeds in one HCLM run ({list(seeds)}) train in one process; "
                         f"this run has {jax.process_count()} (jax.distributed): start one "
                         "several-process run per seed (--seed S), or drop the distributed "
                         "variables for a one-process --seeds run")
    task_obj, task_name = hclm_config.task_object(task_name, config)
    run_dir = Path(run_dir)
    results_path = checkpoints.results_path(run_dir, resume, RESULTS_FILE)
    policy_obj, option_name = hrl_train._resolve_pick_place(task_name, config, pick_place_policy)
    hc, b, n = config.hrl, config.num_envs, len(seeds)
    cfgs = [seed_config(config, s) for s in seeds]
    dirs = [seed_dir(run_dir, s) for s in seeds]
    mgrs = [checkpoints.CheckpointManager(d / "checkpoints", {"task": task_name,
                                                              **c.checkpoint_config()},
                                          metric=BEST_METRIC) for c, d in zip(cfgs, dirs)]
    latest = [m.latest_step() for m in mgrs]
    if any(x is not None for x in latest) and not resume:
        raise checkpoints.CheckpointError(
            f"{run_dir} already holds seed checkpoints (latest epochs {latest}); pass "
            "resume=True (--resume) to continue, or choose another run directory")
    rt = hrl_train._runtime_for(task_obj if task_obj is not None else task_name, cfgs[0],
                                policy_obj)
    exact = hrl_train._tree_bytes(jax.eval_shape(rt.buffer.init)) <= \
        hrl_train.EXACT_RESUME_MAX_BYTES
    starts = [hrl_train._start(mgrs[i], rt, cfgs[i], latest[i],
                               None if init_variables is None else init_variables[i], exact)
              for i in range(n)]
    carries = [x[0] for x in starts]
    run_keys = [x[1] for x in starts]
    epochs = [x[2] for x in starts]
    val_seeds = (seeds_lib.validation_seeds(hc.validation_episodes) if validation_seeds is None
                 else np.asarray(validation_seeds, np.int64))
    tst_seeds = (seeds_lib.test_seeds(hc.test_episodes) if test_seeds is None
                 else np.asarray(test_seeds, np.int64))
    writers = []
    for d, e in zip(dirs, epochs):
        metrics_lib.rewind(d, e)
        writers.append(metrics_lib.MetricsWriter(d, metrics_lib.last_wall_time(d)))
    k_act = jnp.stack([jax.random.fold_in(k, 1) for k in run_keys])
    k_upd = jnp.stack([jax.random.fold_in(k, 2) for k in run_keys])
    fresh = [FreshWorlds(rt.reset, b, rt.select) for _ in seeds]
    sp = SeedPrograms(rt, n)
    bar = metrics_lib.progress_bar(n * hc.epochs * hc.episodes_per_epoch,
                                   sum(epochs) * hc.episodes_per_epoch,
                                   f"HCLM episodes ({n} seeds)", config.progress)
    metrics_lib.status(f"HCLM on {task_name}, seeds {', '.join(map(str, seeds))}: epochs "
                       f"{min(epochs) + 1}..{hc.epochs} of {hc.episodes_per_epoch} episodes, "
                       f"{b} worlds per seed, option: {option_name}; compiling")
    if jax.default_backend() == "cpu":
        metrics_lib.status(f"note: on XLA:CPU the {n} vmapped seeds run slower per seed than "
                           "one-seed runs (2 seeds: about 3x, docs/results.md session 21); on a "
                           "CPU, one-seed runs one after another finish sooner")
    title = f"{method_name(config, option_name)} on {task_name} ({config.preset} preset)"
    stopped = False

    def first_step():
        metrics_lib.status(f"HCLM: first batched env step and update of {n} seeds done "
                           f"(compiled) after {time.perf_counter() - t_start:.0f} s")

    first_round = True
    while min(epochs) < hc.epochs:
        active = np.array([e == min(epochs) for e in epochs])
        carries, records = train_epoch_seeds(sp, config, carries, epochs, active, k_act, k_upd,
                                             fresh, bar, first_step if first_round else None)
        first_round = False
        for i in np.nonzero(active)[0]:
            epochs[i] += 1
            ev = hrl_train._validate_and_save(rt, cfgs[i], mgrs[i], writers[i], dirs[i],
                                              carries[i], epochs[i], records[i], run_keys[i],
                                              val_seeds, exact, f"{title}, seed {seeds[i]}")
            bar.set_postfix({f"val_{seeds[i]}": f"{ev['success_rate']:.2f}"})
        if config.time_budget_s > 0 and time.perf_counter() - t_start > config.time_budget_s:
            stopped = min(epochs) < hc.epochs
            break
    bar.close()
    per_seed = []
    for i in range(n):
        res = hrl_train._test_best(rt, cfgs[i], mgrs[i], writers[i], run_keys[i], carries[i],
                                   epochs[i], task_name, option_name, val_seeds, tst_seeds,
                                   starts[i][3], stopped)
        res["part_of"] = str(run_dir / RESULTS_FILE)  # the report lists the run, not each seed
        per_seed.append(hrl_train._write_results(
            res, cfgs[i], dirs[i], checkpoints.results_path(dirs[i], True, RESULTS_FILE),
            writers[i], t_start, None))
    pp_only = (hrl_train.pick_place_only(rt, tst_seeds)
               if config.compare_pick_place_only and len(tst_seeds) else None)
    results = seed_results(per_seed, seeds, config)
    if pp_only is not None:
        results.update(hrl_train.pp_only_fields(pp_only))
    run_s = max(r["run_wall_time_s"] for r in per_seed)
    return _write_seed_results(results, config, run_dir, results_path, t_start, run_s, pp_only)


def seed_results(per_seed: Sequence[dict], seeds: Sequence[int], config: HCLMConfig) -> dict:
    """A several-seed run's results from its seeds' ``results.json`` dicts: the one-seed fields
    shared by every seed, ``MEAN_FIELDS`` as the mean over seeds (also ``NAME_mean``) with
    ``NAME_std`` (ddof 0), ``test_physics_failures`` summed, and ``seeds`` / ``per_seed``."""
    out = {k: v for k, v in per_seed[0].items() if k not in PER_SEED_ONLY}
    for name in MEAN_FIELDS:
        values = [float(r[name]) for r in per_seed]
        out[name] = out[f"{name}_mean"] = float(np.mean(values))
        out[f"{name}_std"] = float(np.std(values))
    out["test_physics_failures"] = int(sum(r["test_physics_failures"] for r in per_seed))
    out["epochs"] = int(min(r["epochs"] for r in per_seed))
    out["updates"] = int(sum(r["updates"] for r in per_seed))
    out["config"] = checkpoints.to_jsonable(config)
    out["seeds"] = [int(s) for s in seeds]
    out["per_seed"] = [{"seed": int(s), "run_dir": f"seed_{int(s)}",
                        **{k: r.get(k) for k in ("test_success_rate", "test_mean_episode_length",
                                                 "test_push_count", "best_epoch",
                                                 "best_validation_success_rate", "epochs",
                                                 "updates", "test_success")}}
                       for s, r in zip(seeds, per_seed)]
    return out


def _write_seed_results(results: dict, config: HCLMConfig, run_dir: Path, path: Path,
                        t_start: float, run_s: float, pp_only: dict | None) -> dict:
    """Add the summary sentence and the timings (``run_s``: the longest seed's run clock) to a
    several-seed run's ``results`` and write them to ``path``."""
    n, seeds = results["test_episodes"], results["seeds"]
    rates = ", ".join(f"{r['test_success_rate']:.2f}" for r in results["per_seed"])
    results["summary"] = (
        f"{results['method']} ({config.preset} preset, option: {results['pick_place_option']}, "
        f"seeds {', '.join(map(str, seeds))}) "
        + ("was not tested" if not n else
           f"solved {results['test_success_rate']:.2f} ± {results['test_success_rate_std']:.2f} "
           f"(mean ± std over seeds; per seed {rates}) of {n} {results['task']} test episodes")
        + ("" if pp_only is None else
           f"; the option alone (Pick&Place-only) solved {round(pp_only['success_rate'] * n)} "
           f"of the same {n}") + ".")
    results.update(metrics_lib.timing_fields(time.perf_counter() - t_start, run_s))
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoints.write_json(path, results)
    return results
