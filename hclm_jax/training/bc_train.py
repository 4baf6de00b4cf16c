"""Behaviour cloning of the pick and place options (issue 4; paper IV-F; DESIGN section 8).

Pieces, each usable alone (settings in ``bc_config``, state and update in ``bc_update``, the
option as a policy in ``bc_policy``; this module holds the data, validation, the loop and the
experiment, and re-exports the rest):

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
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import runtime, sharding
from hclm_jax.env import tasks
from hclm_jax.env.env import Env
from hclm_jax.networks.transporter import PickNet, PlaceNet, TransporterConfig
from hclm_jax.training import (checkpoints, curves, demos, interrupts, metrics as metrics_lib,
                               presets, rollout)
from hclm_jax.training import seeds as seeds_lib

# Re-exported: the pieces now live in bc_config (settings), bc_update (state and update) and
# bc_policy (the option as a policy); ``bc_train.NAME`` keeps working for each.
from hclm_jax.training.bc_config import (
    BEST_METRIC, CPU_LEARNING_RATE, CPU_WIDTH, METHODS, TRANSITION_KEYS, TrainConfig,
    config_from_checkpoint, network_config, preset_config, seed_metric)
from hclm_jax.training.bc_policy import (
    TransporterAgent, greedy_actions, load_agent, load_seed_agents, params_policy)
from hclm_jax.training.bc_update import (
    NetState, Networks, TrainState, abstract_train_state, default_init, init_train_state,
    make_chunk_fn, make_networks, preprocess, sample_batch, sampled_update, seed_slice,
    stack_seeds, train_chunk, update_step)

__all__ = [  # the re-exported names above, and this module's own
    "PickNet", "PlaceNet", "BEST_METRIC", "CPU_LEARNING_RATE", "CPU_WIDTH", "METHODS", "TRANSITION_KEYS", "TrainConfig",
    "config_from_checkpoint", "network_config", "preset_config", "seed_metric", "TransporterAgent",
    "greedy_actions", "load_agent", "load_seed_agents", "params_policy", "NetState", "Networks", "TrainState",
    "abstract_train_state", "default_init", "init_train_state", "make_chunk_fn", "make_networks",
    "preprocess", "sample_batch", "sampled_update", "seed_slice", "stack_seeds", "train_chunk",
    "update_step", "seed_keys", "seed_results",
    "transitions_from_dataset", "check_transitions", "device_data", "Evaluator",
    "make_env_evaluator", "summarize_episodes", "TrainResult", "Learner", "transporter_learner",
    "make_train",
    "default_dataset_path", "load_or_collect_demos", "summary_sentence", "run_experiment"]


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


# -- validation / test ------------------------------------------------------------------------

Evaluator = Callable[[TransporterAgent, np.ndarray], dict]


def make_env_evaluator(task_name: str, batch_size: int, progress: bool = False) -> Evaluator:
    """``evaluate(agent, seeds) -> {"success_rate", "mean_length", "episodes", "env_steps_per_s"}``:
    greedy episodes of ``task_name``, ``batch_size`` at a time (``rollout.run_episodes``). The
    env is built once and reused by every call (its step compiles once), and the agent's weights
    are an argument of the compiled policy (``params_policy``), so new weights of the same
    networks do not recompile."""
    env = Env(tasks.make(task_name))

    def evaluate(agent: TransporterAgent, seeds) -> dict:
        out = rollout.run_episodes(env, agent.rollout_policy, np.asarray(seeds), batch_size,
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

@dataclasses.dataclass(frozen=True)
class Learner:
    """The networks a BC run clones into, as ``make_train`` and ``run_experiment`` use them
    (``transporter_learner``: the Transporter / two-stream nets of ``TrainConfig.network``;
    ``romannet_bc_train.learner``: RoManNet-demo's GR-ConvNets).

    Attributes:
      check: ``check(data)`` raises ``ValueError`` on transitions the nets cannot train on.
      init: ``init(key) -> state``, a fresh train state with an int ``step``.
      abstract: ``abstract() -> state`` shapes and dtypes (the restore target of a checkpoint).
      chunk: ``chunk(state, data, key) -> (state, mean metrics)`` of ``log_every`` updates on
        the device transitions (``device_data``); metrics hold ``loss_pick``, ``loss_place``,
        ``acc_pick`` and ``acc_place``. The input state's buffers may be donated.
      agent: ``agent(state) -> agent`` with ``rollout_policy`` and ``variables`` (what
        ``make_env_evaluator`` runs).
      load: ``load(checkpoint, step) -> (agent, step)`` from a checkpoint of this learner.
      n_seeds: 0 for one seed; S > 0 for a seed-stacked learner (``TrainConfig.seeds``): ``init``
        takes S keys, states and ``chunk``'s key and metrics have a leading seed axis [S],
        ``agent`` takes one seed's state (``bc_update.seed_slice``) and ``load`` returns a list
        of S agents and a list of S steps (with "best", each seed's own best step).
    """

    check: Callable[[Mapping[str, Any]], None]
    init: Callable[[jax.Array], Any]
    abstract: Callable[[], Any]
    chunk: Callable
    agent: Callable[[Any], Any]
    load: Callable
    n_seeds: int = 0


def transporter_learner(config: TrainConfig, init_fn: Callable | None = None) -> Learner:
    """``Learner`` of the pick and place nets of ``config.network`` (Transporter or two-stream);
    ``init_fn``: ``init_train_state``'s network initialiser."""
    nets = make_networks(config.network, config.bc.learning_rate,
                         config.bc.flat_optimizer)
    if config.seeds:
        return _seeds_learner(config, nets, init_fn)

    def load(checkpoint, step):
        agent, _, step = load_agent(checkpoint, step)
        return agent, step

    return Learner(check=lambda data: check_transitions(data, config.network),
                   init=lambda key: init_train_state(nets, key, init_fn=init_fn),
                   abstract=lambda: abstract_train_state(nets),
                   chunk=make_chunk_fn(nets, config),
                   agent=lambda state: TransporterAgent.from_state(config.network, state),
                   load=load)


def _seeds_learner(config: TrainConfig, nets: Networks, init_fn: Callable | None) -> Learner:
    """The seed-stacked ``Learner`` of ``config.seeds`` (``Learner.n_seeds``)."""
    n = len(config.seeds)

    def init(keys):  # each seed initialised as its own run is, then stacked
        return stack_seeds([init_train_state(nets, keys[i], init_fn=init_fn) for i in range(n)])

    def abstract():
        return abstract_train_state(nets, n)

    def agent(state):
        return TransporterAgent.from_state(config.network, state)

    def load(checkpoint, step):
        loaded = load_seed_agents(checkpoint, step, config)
        return [a for _, a, _ in loaded], [st for _, _, st in loaded]

    return Learner(check=lambda data: check_transitions(data, config.network), init=init,
                   abstract=abstract, chunk=make_chunk_fn(nets, config, n_seeds=n),
                   agent=agent, load=load, n_seeds=n)


def _step_of(state) -> int:
    """The update count of a train state (one seed's, or the first seed's of a stacked one:
    all seeds update together)."""
    return int(np.asarray(state.step).reshape(-1)[0])


def seed_keys(config: TrainConfig) -> jax.Array:
    """The run key of ``config``: ``PRNGKey(seed)``, or with ``seeds`` the stacked [S, 2]
    ``PRNGKey`` of each seed (each what a one-seed run of that seed starts from)."""
    if not config.seeds:
        return jax.random.PRNGKey(config.seed)
    return jnp.stack([jax.random.PRNGKey(s) for s in config.seeds])


def _seed_records(prefix: str, per_seed: list[Mapping[str, Any]], seeds) -> dict:
    """Flat record of per-seed metric dicts: ``prefix/NAME`` the mean over seeds,
    ``prefix/NAME_std`` the standard deviation (ddof 0) and ``prefix/seed_S/NAME`` each seed."""
    out = {}
    for name in per_seed[0]:
        values = [float(m[name]) for m in per_seed]
        out[f"{prefix}/{name}"] = float(np.mean(values))
        out[f"{prefix}/{name}_std"] = float(np.std(values))
        for s, v in zip(seeds, values):
            out[f"{prefix}/seed_{s}/{name}"] = v
    return out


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
               progress: bool = True, learner: Learner | None = None
               ) -> Callable[[jax.Array], TrainResult]:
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
      learner: the networks trained (default ``transporter_learner(config, init_fn)``); with
        another learner ``config`` needs only the schedule fields (``steps``, ``log_every``,
        ``eval_every``, ``eval_episodes``, ``batch_size``, ``time_budget_s``, ``task``,
        ``method``, ``preset``) and ``checkpoint_config()``.
    """
    learner = transporter_learner(config, init_fn) if learner is None else learner
    learner.check(data)
    run_dir = Path(run_dir)
    chunk = learner.chunk
    val_seeds = (seeds_lib.validation_seeds(config.eval_episodes) if validation_seeds is None
                 else np.asarray(validation_seeds))

    n_seeds = learner.n_seeds
    run_seeds = config.run_seeds

    def train(key: jax.Array) -> TrainResult:
        """``key``: the run key; for a seed-stacked learner one key per seed [S] (raw: [S, 2],
        ``seed_keys``)."""
        if n_seeds:
            if len(key) != n_seeds:
                raise ValueError(f"{len(key)} run keys for {n_seeds} seeds")
            ks = jax.vmap(jax.random.split)(key)
            k_init, k_train = ks[:, 0], ks[:, 1]
        else:
            k_init, k_train = jax.random.split(key)
        # A several-seed run also keeps each seed's own best step (tested there).
        ckpt = checkpoints.CheckpointManager(
            run_dir / "checkpoints", config.checkpoint_config(), metric=BEST_METRIC,
            also_keep=tuple(seed_metric(s) for s in run_seeds) if n_seeds else ())
        latest = ckpt.latest_step()
        resumed_from = None
        if latest is not None and not resume:
            raise checkpoints.CheckpointError(
                f"{ckpt.root} already holds checkpoints (latest step {latest}); pass resume=True "
                "(--resume) to continue, or choose another run directory")
        if latest is not None:
            state, _ = ckpt.restore(learner.abstract(), "latest")
            resumed_from = _step_of(state)
        else:
            state = learner.init(k_init)
        step = _step_of(state)
        metrics_lib.rewind(run_dir, step)  # records a killed run wrote after its checkpoint
        writer = metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir))
        # One copy per device of the state and the demos; each update's samples are split over
        # the devices (``bc_update.update_step``, hclm_jax.sharding).
        state, dev_data = sharding.replicate((state, device_data(data)))
        bar = metrics_lib.progress_bar(config.steps, step, f"BC {config.method}", progress)
        t_start = time.perf_counter()
        out_of_time = False
        say = metrics_lib.status
        say(f"BC {config.method} on {config.task}: {len(data['p0'])} transitions, updates "
            f"{step}..{config.steps} at batch {config.batch_size}; compiling the update "
            f"({config.log_every} per chunk)")
        while step < config.steps:
            interrupts.check()  # SIGTERM / Ctrl-C stop the run here (experiments.train)
            t0 = time.perf_counter()
            k_chunk = (jax.vmap(jax.random.fold_in, in_axes=(0, None))(k_train, step) if n_seeds
                       else jax.random.fold_in(k_train, step))
            state, m = chunk(state, dev_data, k_chunk)
            m = sharding.to_host(m)
            per_seed = [{k: v[i] for k, v in m.items()} for i in range(n_seeds)]
            if n_seeds:
                m = {k: float(np.mean(v)) for k, v in m.items()}
            dt = time.perf_counter() - t0
            step += config.log_every
            say(f"BC step {step}/{config.steps}: loss pick {m['loss_pick']:.3f} place "
                f"{m['loss_place']:.3f}, acc pick {m['acc_pick']:.2f} place {m['acc_place']:.2f} "
                f"({config.log_every / dt:.2f} updates/s)")
            bar.update(config.log_every)
            record = (_seed_records("train", per_seed, run_seeds) if n_seeds
                      else metrics_lib.flatten("train", m))
            record["train/steps_per_s"] = config.log_every / dt
            record["train/samples_per_s"] = config.log_every * config.batch_size / dt
            bar.set_postfix(loss_pick=f"{m['loss_pick']:.3f}", loss_place=f"{m['loss_place']:.3f}")
            out_of_time = (config.time_budget_s > 0
                           and time.perf_counter() - t_start > config.time_budget_s)
            checkpoint = step % config.eval_every == 0 or step >= config.steps or out_of_time
            if checkpoint:
                if evaluate_fn is not None and config.eval_episodes > 0:
                    t1 = time.perf_counter()
                    say(f"BC step {step}: validating on {len(val_seeds)} episodes")
                    if n_seeds:  # each seed on the same episodes; ranked by the mean
                        evs = [evaluate_fn(learner.agent(seed_slice(state, i)), val_seeds)
                               for i in range(n_seeds)]
                        record.update(_seed_records("eval", evs, run_seeds))
                        ev = {k: record[f"eval/{k}"] for k in ("success_rate", "mean_length")}
                    else:
                        ev = evaluate_fn(learner.agent(state), val_seeds)
                        record.update(metrics_lib.flatten("eval", ev))
                    record["eval/wall_s"] = time.perf_counter() - t1
                    say(f"BC step {step}: validation success {ev['success_rate']:.2f}, mean "
                        f"length {ev['mean_length']:.2f} ({record['eval/wall_s']:.0f} s)")
            # The record before the checkpoint: a run killed between the two redoes this step
            # when resumed, and ``metrics_lib.rewind`` drops the record first.
            writer.write(step, record)
            if checkpoint:
                ckpt.save(step, state, {k: v for k, v in record.items() if k.startswith("eval/")})
            if "eval/success_rate" in record and sharding.is_main_process():
                curves.write_learning_curve(run_dir, f"BC {config.method} on {config.task} "
                                                     f"({config.preset} preset)")
            if out_of_time:
                break
        bar.close()
        return TrainResult(state=state, best_step=ckpt.best_step(), checkpoint_dir=ckpt.root,
                           wall_time=writer.wall_time(), resumed_from=resumed_from,
                           steps_done=step, stopped_by_time_budget=out_of_time)

    return train


# -- the experiment -------------------------------------------------------------------------------

def default_dataset_path(data_dir: str | os.PathLike, task: str, n_demos: int) -> Path:
    return Path(data_dir) / f"{task}-{n_demos}"


def load_or_collect_demos(config: TrainConfig, dataset_path: Path, batch_size: int = 16,
                          progress: bool = True):
    """Open the demo dataset at ``dataset_path``, first collecting ``config.n_demos`` oracle
    demos of ``config.task`` there (``demos.collect_demos`` on train seeds, ``batch_size`` envs
    at a time) if it does not exist. Raises ``demos.DatasetError`` if collection falls short."""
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
    text = f"The {config.method} trained by BC for {steps_done} updates on {config.n_demos} demos "
    if not n:  # --test-episodes 0: nothing to count (the rate is NaN)
        return text + "was not tested."
    text += (f"solved {round(test['success_rate'] * n)} of {n} {config.task} test episodes "
             f"(mean length {test['mean_length']:.2f})")
    if untrained is not None:
        text += (f"; with its untrained initial weights the same network solved "
                 f"{round(untrained['success_rate'] * n)} of the same {n}")
    return text + "."


def seed_results(seeds, tests: list[dict], untrained: list[dict] | None = None,
                 steps: list[int] | None = None) -> dict:
    """The several-seed fields of a BC ``results.json``: ``seeds``, ``per_seed`` (each seed's
    test success rate and mean length, the step it was tested at (``steps``: its own best
    step) and its untrained networks' rate if measured) and the standard deviations over
    seeds (ddof 0) beside the means that the one-seed fields hold."""
    rows = []
    for i, (s, t) in enumerate(zip(seeds, tests)):
        row = {"seed": int(s), "test_success_rate": t["success_rate"],
               "test_mean_episode_length": t["mean_length"]}
        if steps is not None:
            row["best_step"] = int(steps[i])
        if untrained is not None:
            row["untrained_test_success_rate"] = untrained[i]["success_rate"]
            row["untrained_test_mean_episode_length"] = untrained[i]["mean_length"]
        rows.append(row)
    out = {"seeds": [int(s) for s in seeds], "per_seed": rows}
    for name in ("test_success_rate", "test_mean_episode_length") + (
            ("untrained_test_success_rate",) if untrained is not None else ()):
        values = [r[name] for r in rows]
        out[f"{name}_mean"] = float(np.mean(values))
        out[f"{name}_std"] = float(np.std(values))
    return out


def run_experiment(config: TrainConfig, run_dir: str | os.PathLike, dataset_path: str | os.PathLike,
                   resume: bool = False, progress: bool = True,
                   evaluator_factory: Callable[[str, int], Evaluator] = make_env_evaluator,
                   test_seeds=None, demo_batch_size: int = 16,
                   learner: Learner | None = None) -> dict:
    """Demos (collected if missing) -> BC -> test of the best checkpoint -> ``results.json``.

    ``learner``: the networks trained (``make_train``; default the Transporter / two-stream nets
    of ``config.network``).

    Returns the results dict: test success rate and mean episode length, seeds, config, device,
    wall time, best step, whether CLIP weights were used.
    """
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    results_path = checkpoints.results_path(run_dir, resume)
    dataset = load_or_collect_demos(config, Path(dataset_path), demo_batch_size, progress)
    data = transitions_from_dataset(dataset, config.n_demos)
    run_dir.mkdir(parents=True, exist_ok=True)  # after the data: a bad dataset leaves no run dir
    evaluate = evaluator_factory(config.task, config.rollout_batch_size)
    learner = transporter_learner(config) if learner is None else learner
    train = make_train(config, data, run_dir, evaluate_fn=evaluate, resume=resume,
                       progress=progress, learner=learner)
    n_seeds = learner.n_seeds
    run_keys = seed_keys(config) if n_seeds else jax.random.PRNGKey(config.seed)
    result = train(run_keys)
    # Several seeds: each seed's own best step (``load_seed_agents``); ``best_step`` below is
    # then the best step by the mean validation over the seeds, and ``per_seed`` holds each.
    agents, best_step = learner.load(result.checkpoint_dir, "best")
    seed_steps = best_step if n_seeds else None
    agents, best_step = (agents, result.best_step) if n_seeds else ([agents], best_step)
    test = (seeds_lib.test_seeds(config.test_episodes) if test_seeds is None
            else np.asarray(test_seeds))
    t1 = time.perf_counter()
    metrics_lib.status(
        f"testing the best checkpoint (step {best_step}) on {len(test)} test episodes"
        if not n_seeds else
        f"testing each of {n_seeds} seeds at its own best step ("
        + ", ".join(f"seed {s}: {st}" for s, st in zip(config.seeds, seed_steps))
        + f") on {len(test)} test episodes")
    tests = [evaluate(a, test) if len(test) else summarize_episodes([], []) for a in agents]
    test_out = tests[0]
    if n_seeds:  # the mean over seeds under the one-seed names; each seed beside it
        seed_record = _seed_records("test", tests, config.seeds)
        test_out = {**test_out, **{k: seed_record[f"test/{k}"]
                                   for k in ("success_rate", "mean_length")}}
    test_wall = time.perf_counter() - t1
    metrics_lib.status(f"test: success {test_out['success_rate']:.2f}, mean length "
                       f"{test_out['mean_length']:.2f} over {test_out['episodes']} episodes "
                       f"({test_wall:.0f} s)")
    record = {**(seed_record if n_seeds else metrics_lib.flatten("test", test_out)),
              "test/wall_s": test_wall}
    untrained = untrained_runs = None
    if config.compare_untrained and len(test):
        metrics_lib.status(f"running the untrained networks on the same {len(test)} test episodes")
        if n_seeds:  # ``make_train``'s init keys
            init_state = learner.init(jax.vmap(jax.random.split)(run_keys)[:, 0])
            untrained_runs = [evaluate(learner.agent(seed_slice(init_state, i)), test)
                              for i in range(n_seeds)]
            u_record = _seed_records("test_untrained", untrained_runs, config.seeds)
            untrained = {**untrained_runs[0], **{k: u_record[f"test_untrained/{k}"]
                                                 for k in ("success_rate", "mean_length")}}
            record.update(u_record)
        else:
            k_init, _ = jax.random.split(run_keys)  # ``make_train``'s init key
            untrained = evaluate(learner.agent(learner.init(k_init)), test)
            record.update(metrics_lib.flatten("test_untrained", untrained))
    metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir)).write(
        result.steps_done, record)
    if sharding.is_main_process():  # one writer of files (hclm_jax.sharding)
        curves.write_learning_curve(run_dir, f"BC {config.method} on {config.task} "
                                             f"({config.preset} preset)")
    use_clip = config.method == "two-stream" and config.network.two_stream.use_clip
    results = {
        "task": config.task, "method": config.method, "preset": config.preset,
        "scale": presets.scale_of(config.preset),
        "test_success_rate": test_out["success_rate"], "test_mean_episode_length": test_out["mean_length"],
        "test_episodes": test_out["episodes"], "test_seeds": [int(s) for s in test],
        "best_step": best_step, "steps": config.steps, "steps_done": result.steps_done,
        "stopped_by_time_budget": result.stopped_by_time_budget, "batch_size": config.batch_size,
        "n_demos": config.n_demos, "n_transitions": int(len(data["p0"])),
        "dataset": str(dataset_path),
        "clip_weights_used": bool(use_clip),
        "clip_weights": config.network.two_stream.clip_weights if use_clip else None,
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
    if n_seeds:
        results.update(seed_results(config.seeds, tests, untrained_runs, seed_steps))
        results["summary"] += (f" Over {n_seeds} seeds ({', '.join(map(str, config.seeds))}) "
                               f"the test success rate was "
                               f"{results['test_success_rate']:.2f} ± "
                               f"{results['test_success_rate_std']:.2f} (mean ± std).")
    if config.method == "two-stream" and not use_clip:
        results["note"] = ("no CLIP weights given: the RGB stream is the lighter encoder trained "
                           "from scratch (TwoStreamConfig.use_clip=False), not CLIP RN50")
    checkpoints.write_json(results_path, results)
    return results
