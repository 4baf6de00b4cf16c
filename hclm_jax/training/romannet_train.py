"""RoManNet's training loop (paper V-B baseline; ``python -m experiments.train --method romannet``).

``run_romannet(task_name, config, run_dir, resume=False)`` trains RoManNet's three GR-ConvNets
(``algorithms.romannet``) by Q-learning alone on batched cluttered envs, validates after each
epoch, keeps the best checkpoint by validation success, tests it and writes ``results.json``
(the keys ``run_hclm`` writes that apply: task, method, preset, test_success_rate,
test_mean_episode_length, test_seeds, test_success, ...).

One batched env step (``RoManNetRunConfig.num_envs`` worlds, done worlds start the next train
episodes through ``hrl_runtime.FreshWorlds``, as HCLM's loop):
1. ``act_batch`` (jitted): all three nets on the observation seen at ``obs_stride``
   (``hrl_runtime.dlan_view``), ``romannet.select_action`` with LAE's epsilon; the map pixels
   become heightmap pixels (``hrl_runtime.dlan_to_env_pixel``) and the place bin the env's bin.
2. The env step (``BatchedEnv``); TPG rewards from the two views, ``info["picked"]``,
   ``info["task_failed"]`` and the task progress (``tpg_batch``).
3. The transitions go to the prioritized replay (``hrl_runtime.store``: physics-failed worlds get
   priority 0); then ``updates_per_step * num_envs`` ``romannet.update_step`` calls on replay
   samples once it holds ``replay.min_size``; new priorities written back; every update's loss
   enters LAE's window and epsilon is updated once per env step (``romannet.lae_update``).

Validation and test are greedy (``RoManNetConfig.eval_epsilon``, 0) through
``rollout.episode_loop`` (``evaluate``) on validation / test seeds, ``num_envs`` at a time. Episode i of
training is train seed ``seeds.train_seeds(1, i)``. ``resume=True`` continues after the latest
checkpoint with an empty replay and fresh worlds on unused train seeds (no exact resume, ours).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.algorithms import romannet as rm
from hclm_jax.algorithms import romannet_update as ru
from hclm_jax.algorithms.hrl_config import ReplayConfig
from hclm_jax.algorithms.replay import make_prioritized_buffer
from hclm_jax.env import tasks
from hclm_jax.env.env import PUSH, Action, BatchedEnv, Env, EnvState
from hclm_jax.env.task import Task
from hclm_jax.networks.grconvnet import GRConvNetConfig
from hclm_jax.training import checkpoints, hclm_config, interrupts, presets, rollout
from hclm_jax.training import metrics as metrics_lib
from hclm_jax.training import seeds as seeds_lib
from hclm_jax.training.hrl_eval import _eval_metrics
from hclm_jax.training.hrl_runtime import (FreshWorlds, _strip, can_update, dlan_to_env_pixel,
                                           dlan_view, store)
from hclm_jax.training.presets import PRESETS

Array = jax.Array
METHOD = "romannet"
BEST_METRIC = "eval/success_rate"
RESULTS_FILE = "results.json"


@dataclasses.dataclass(frozen=True)
class RoManNetRunConfig:
    """Settings of a RoManNet run (frozen, typed; bad values raise ``ValueError``).

    Attributes:
      algo: networks, TPG, LAE and Q-learning constants (``romannet.RoManNetConfig``);
        ``algo.image_shape`` must be the heightmap divided by ``obs_stride``.
      num_envs: worlds stepped at once in training, validation and test. Ours: as HCLM's
        presets (64 ``default``, 1 ``cpu``, 2 ``small``).
      obs_stride: the nets see every ``obs_stride``-th heightmap pixel (``dlan_view``), a
        divisor of 320 and 160. Ours: as HCLM's presets (1 ``default``, 4 ``cpu`` / ``small``).
      epochs, episodes_per_epoch, validation_episodes, test_episodes: the protocol (paper V-B:
        validation after each epoch on 100 episodes, the best tested on 100). Ours: HCLM's
        preset values, so that both methods get the same budget of episodes.
      updates_per_step: updates per transition added. Ours: 1 (the release does one online and
        one replayed update per action at batch 1; ours samples every update from the replay).
      replay: prioritized replay (``ReplayConfig``, HCLM's). Ours: HCLM's preset values.
      seed: seed of the nets' init, exploration and replay sampling.
      task_settings: ``task.KEY=VALUE`` overrides of the task's default config
        (``experiments.train --set task.*``, e.g. ``task.clutter.layout=pile`` for the paper's
        Table V), as ``HCLMConfig.task_settings``: the run trains on them, records them in
        ``results.json`` and ``evaluate_run`` applies them again. Ours: () (the task's default).
      progress: tqdm bars on stderr.
      time_budget_s: wall seconds after which no further epoch starts (0: none), as HCLM's.
      preset: label of the preset the settings came from.
    """

    algo: rm.RoManNetConfig = dataclasses.field(default_factory=rm.RoManNetConfig)
    num_envs: int = 64
    obs_stride: int = 1
    epochs: int = 20
    episodes_per_epoch: int = 100
    validation_episodes: int = 100
    test_episodes: int = 100
    updates_per_step: int = 1
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    seed: int = 0
    task_settings: tuple[str, ...] = ()
    progress: bool = True
    time_budget_s: float = 0.0
    preset: str = "custom"

    def __post_init__(self):
        check.instance_of(self, "algo", rm.RoManNetConfig)
        check.require(self, "task_settings", isinstance(self.task_settings, tuple) and all(
            isinstance(x, str) and x.startswith("task.") and "=" in x for x in self.task_settings),
            "a tuple of task.KEY=VALUE strings")
        check.instance_of(self, "replay", ReplayConfig)
        check.instance_of(self, "preset", str)
        check.boolean(self, "progress")
        for name in ("num_envs", "obs_stride", "epochs", "episodes_per_epoch",
                     "updates_per_step"):
            check.positive_int(self, name)
        for name in ("validation_episodes", "test_episodes", "seed"):
            check.non_negative_int(self, name)
        check.real(self, "time_budget_s", 0, unit="s", note="0: no budget")
        h, w = workspace.IMAGE_SHAPE
        s = self.obs_stride
        check.require(self, "obs_stride", h % s == 0 and w % s == 0,
                      f"a divisor of the {h}x{w} heightmap's sides")
        check.require(self, "algo.image_shape", tuple(self.algo.image_shape) == (h // s, w // s),
                      f"{(h // s, w // s)} for obs_stride={s}", tuple(self.algo.image_shape))
        check.require(self, "replay.buffer_size", self.replay.buffer_size >= self.num_envs,
                      f">= num_envs ({self.num_envs})", self.replay.buffer_size)

    def checkpoint_config(self) -> dict:
        """What a resumed run must agree with: all but the budget and the progress bars."""
        d = checkpoints.to_jsonable(self)
        for k in ("epochs", "validation_episodes", "test_episodes", "progress", "time_budget_s",
                  "preset"):
            d.pop(k)
        return d


def preset_config(preset: str = "default", **overrides) -> RoManNetRunConfig:
    """``RoManNetRunConfig`` of a preset, with top-level overrides (None values ignored).

    - ``default`` (one GPU): the release's GR-ConvNet width 32 at full resolution, 36 place
      bins, 64 envs, HCLM's default budget (20 epochs x 100 episodes, 100 validation and test
      episodes, replay 10k, batch 8).
    - ``cpu``: HCLM's ``cpu`` preset sizes (heightmap / 4, one world, 6 x 20 episodes, 10
      validation, 100 test, replay 2000 batch 4 from 8, target period 50), GR-ConvNet width 8
      and 12 place bins (every third of the env's 36: each step runs 12 + 1 + 12 = 25 net
      passes to act and again for V'; ours, to fit a 2-core CPU).
    - ``small`` (smoke run, learns nothing): width 2 with one residual block, 4 place bins,
      2 envs, 1 epoch of 2 episodes, 2 validation and 2 test episodes, replay 64 batch 2.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    h, w = workspace.IMAGE_SHAPE
    if preset == "default":
        algo = rm.RoManNetConfig(network=GRConvNetConfig(dtype=presets.compute_dtype(preset)))
        base = RoManNetRunConfig(algo=algo)
    elif preset == "cpu":
        algo = rm.RoManNetConfig(network=GRConvNetConfig(width=8), image_shape=(h // 4, w // 4),
                                 place_rotations=12, target_update_period=50)
        base = RoManNetRunConfig(algo=algo, num_envs=1, obs_stride=4, epochs=6,
                                 episodes_per_epoch=20, validation_episodes=10,
                                 test_episodes=100,
                                 replay=ReplayConfig(buffer_size=2000, batch_size=4, min_size=8))
    else:
        algo = rm.RoManNetConfig(network=GRConvNetConfig(width=2, n_residual=1),
                                 image_shape=(h // 4, w // 4), place_rotations=4,
                                 target_update_period=10)
        base = RoManNetRunConfig(algo=algo, num_envs=2, obs_stride=4, epochs=1,
                                 episodes_per_epoch=2, validation_episodes=2, test_episodes=2,
                                 replay=ReplayConfig(buffer_size=64, batch_size=2, min_size=2))
    overrides = {"preset": preset, **overrides}
    return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})


# -- jitted pieces (module level, bound with functools.partial) ----------------------------------

def act_one(config: rm.RoManNetConfig, stride: int, variables: dict, key: Array,
            state: EnvState, epsilon: Array) -> tuple[Action, dict]:
    """RoManNet's action for one world: (``Action``, record of the choice in map coordinates and
    the view of o_tm1: ``rgb`` [h, w, 3] uint8, ``height`` [h, w] float16)."""
    rgb, height = dlan_view(state.obs.rgb, state.obs.height, stride)
    maps = rm.q_maps(variables, rm.rgbd(rgb, height)[None], config)
    c = rm.select_action(key, maps.push[0], maps.pick[0], maps.place[0], epsilon, config)
    is_push = c.primitive == PUSH
    push_p = dlan_to_env_pixel(jnp.stack([c.push_u, c.push_v]), stride)
    pick_p = dlan_to_env_pixel(jnp.stack([c.pick_u, c.pick_v]), stride)
    place_p = dlan_to_env_pixel(jnp.stack([c.place_u, c.place_v]), stride)
    action = Action(primitive=c.primitive, p0=jnp.where(is_push, push_p, pick_p),
                    p1=jnp.where(is_push, 0, place_p).astype(jnp.int32),
                    rot=jnp.where(is_push, c.push_k,
                                  rm.place_bin_to_env(c.place_k, config)).astype(jnp.int32))
    record = {"push_k": c.push_k, "push_u": c.push_u, "push_v": c.push_v, "pick_u": c.pick_u,
              "pick_v": c.pick_v, "place_k": c.place_k, "place_u": c.place_u,
              "place_v": c.place_v, "is_random": c.is_random, "rgb": rgb, "height": height}
    return action, record


def tpg_batch(config: rm.RoManNetConfig, primitive: Array, height_tm1: Array, height_t: Array,
              picked: Array, progress_tm1: Array, progress_t: Array, task_failed: Array
              ) -> rm.TPGRewards:
    """``romannet.tpg_rewards`` of a batch ([B] each; views [B, h, w])."""
    changed = jax.vmap(functools.partial(rm.scene_changed, config=config))(height_tm1, height_t)
    return jax.vmap(functools.partial(rm.tpg_rewards, config=config))(
        primitive == PUSH, changed, picked, progress_tm1, progress_t, task_failed)


def transition_spec(config: RoManNetRunConfig) -> dict:
    """One replay item (``jax.ShapeDtypeStruct``s; uint8 colour, float16 height)."""
    h, w = config.algo.image_shape
    s, i32, f32 = jax.ShapeDtypeStruct, jnp.int32, jnp.float32
    ints = ("push_k", "push_u", "push_v", "pick_u", "pick_v", "place_k", "place_u", "place_v")
    return {"rgb_tm1": s((h, w, 3), jnp.uint8), "height_tm1": s((h, w), jnp.float16),
            "rgb_t": s((h, w, 3), jnp.uint8), "height_t": s((h, w), jnp.float16),
            "is_push": s((), jnp.bool_), **{k: s((), i32) for k in ints},
            "r_push": s((), f32), "r_pick": s((), f32), "r_place": s((), f32),
            "done_t": s((), jnp.bool_)}


def to_batch(items: dict, weights: Array) -> ru.Batch:
    """Replay items [B, ...] -> ``romannet.Batch``."""
    obs = lambda t: rm.rgbd(items[f"rgb_{t}"], items[f"height_{t}"])  # noqa: E731
    return ru.Batch(obs_tm1=obs("tm1"), obs_t=obs("t"), weights=weights,
                    **{k: items[k] for k in ru.Batch._fields
                       if k not in ("obs_tm1", "obs_t", "weights")})


def sampled_update(config: rm.RoManNetConfig, buffer, train_state: ru.TrainState, replay_state,
                   key: Array, beta: Array):
    """One ``romannet.update_step`` on a prioritized sample, priorities written back."""
    sample = buffer.sample(replay_state, key, beta)
    train_state, m, priorities = ru.update_step(train_state, to_batch(sample.items,
                                                                      sample.weights), config)
    return train_state, buffer.update_priorities(replay_state, sample.indices, priorities), m


class Runtime:
    """The env and the jitted pieces of a run (built once per ``run_romannet``)."""

    def __init__(self, task: str | Task, config: RoManNetRunConfig):
        self.config = config
        task = tasks.make(task) if isinstance(task, str) else task
        self.env = Env(task)
        self.batched = BatchedEnv(self.env)
        r = config.replay
        self.buffer = make_prioritized_buffer(r.buffer_size, r.batch_size, r.alpha, r.beta_start,
                                              transition_spec(config), min_size=r.min_size,
                                              priority_eps=r.priority_eps)
        algo, s = config.algo, config.obs_stride
        self.act = jax.jit(jax.vmap(functools.partial(act_one, algo, s),
                                    in_axes=(None, 0, 0, None)))
        self.tpg = jax.jit(functools.partial(tpg_batch, algo))
        self.view = jax.jit(functools.partial(dlan_view, stride=s))
        self.store = jax.jit(functools.partial(store, self.buffer), donate_argnums=(0,))
        self.can_update = jax.jit(functools.partial(can_update, self.buffer))
        self.update = jax.jit(functools.partial(sampled_update, algo, self.buffer),
                              donate_argnums=(0, 1))
        self.lae = jax.jit(functools.partial(rm.lae_update, config=algo))
        self.select = jax.jit(rollout.select_worlds)

    def reset(self, keys: Array) -> EnvState:
        return _strip(self.batched.reset(keys))

    def step(self, state: EnvState, action: Action) -> tuple[EnvState, dict]:
        new = self.batched.step(state, action, check=False)
        return _strip(new), new.info


def abstract_checkpoint(config: RoManNetRunConfig) -> dict:
    """Shapes and dtypes of a checkpoint's pytree (restore target)."""
    build = lambda k: checkpoints.run_tree(ru.init_train_state(k, config.algo), 0, k, 0, 0, 0)  # noqa: E731
    return jax.eval_shape(build, jax.random.PRNGKey(0))


def evaluate(rt: Runtime, variables: dict, seeds, key: Array) -> dict:
    """Episodes on ``seeds`` with epsilon ``algo.eval_epsilon`` (0: greedy), ``num_envs`` at a
    time, each world starting the next episode when its own ends (``rollout.episode_loop``,
    the loop of ``hrl_eval.evaluate``, with the training run's compiled act and step); the n-th
    batched step uses the key ``fold_in(key, n)`` split over the worlds (with ``eval_epsilon``
    0, the default, no action reads it). Returns success_rate, mean_episode_length, episodes,
    success, length, env_steps_per_s, wall_s."""
    b = rt.config.num_envs
    max_steps = int(rt.env.task.max_steps)
    eps = jnp.float32(rt.config.algo.eval_epsilon)
    seeds = np.asarray(seeds, np.int64).reshape(-1)
    success, length = np.zeros(len(seeds), bool), np.zeros(len(seeds), np.int64)
    t0 = time.perf_counter()
    calls = itertools.count()

    def reset(batch):
        reset_keys, _ = rollout.episode_keys(batch)
        return rt.reset(reset_keys), None

    def act(_ctx, state, _t):
        keys = jax.random.split(jax.random.fold_in(key, next(calls)), b)
        action, _ = rt.act(variables, keys, state, eps)
        return action, None, None

    def step(state, action, active):
        new, info = rt.step(state, action)
        return rt.select(jnp.asarray(active), new, state), info

    def on_end(eps, worlds, state, _invalid):
        success[eps] = np.asarray(state.success)[worlds]
        length[eps] = np.asarray(state.steps)[worlds]

    env_steps = rollout.episode_loop(seeds, b, max_steps, reset, act, step, None, on_end)
    wall = time.perf_counter() - t0
    mean = lambda a: float(np.mean(a)) if len(a) else float("nan")  # noqa: E731
    return {"success_rate": mean(success), "mean_episode_length": mean(length),
            "episodes": int(len(success)), "success": [bool(x) for x in success],
            "length": [int(x) for x in length], "env_steps_per_s": env_steps / max(wall, 1e-9),
            "wall_s": wall}


def is_romannet_checkpoint(path) -> bool:
    """True if ``path`` (run, checkpoints or step directory) holds a ``--method romannet`` run's
    checkpoint (its ``config.json`` has RoManNet's ``algo`` and LAE settings)."""
    try:
        saved = checkpoints.load_config(checkpoints.checkpoint_root(path))
    except checkpoints.CheckpointError:
        return False
    return (isinstance(saved, dict) and isinstance(saved.get("algo"), dict)
            and "lae_beta" in saved["algo"] and "num_envs" in saved)


def config_from_checkpoint(directory) -> RoManNetRunConfig:
    """The ``RoManNetRunConfig`` of a run's ``checkpoints/config.json`` (the fields
    ``checkpoint_config`` leaves out take their defaults)."""
    saved = dict(checkpoints.load_config(directory))
    saved.pop("task", None)  # ``run_romannet`` records the task beside the config
    return checkpoints.from_jsonable(RoManNetRunConfig, saved)


def evaluate_run(run_dir: str | os.PathLike, task_name: str | Task | None = None,
                 episodes: int = 100, step: int | str = "best", split: str = "test",
                 n_additional: int | None = None, task_settings=(),
                 batch_size: int | None = None) -> dict:
    """Greedy evaluation of a saved RoManNet run, e.g. on more grey cubes (paper Table V).

    Args:
      run_dir: a ``--method romannet`` run directory (``checkpoints/`` and ``results.json``).
      task_name: task to run (default: the run's), or a ``Task`` object (then ``n_additional``
        and ``task_settings`` must be empty).
      episodes: episodes on the ``split`` seeds (``seeds.test_seeds`` / ``validation_seeds``).
      step: "best", "latest" or an epoch.
      split: "test" or "validation".
      n_additional: grey cubes (``ClutterConfig.n_additional``; default: the run's task's).
      task_settings: more ``task.KEY=VALUE`` settings, after the run's own
        ``RoManNetRunConfig.task_settings`` and ``n_additional`` (as for HCLM runs).
      batch_size: worlds stepped at once (default: the run's ``num_envs``). With greedy
        evaluation (``eval_epsilon`` 0, the default) no action reads a key, so the result does
        not depend on it; each world starts its next episode when its own ends.
    Returns:
      ``evaluate``'s dict plus task, trained_on, method ("romannet"), task_settings,
      n_additional, epoch, pick_place_option and the run's labels (preset, scale,
      pick_place_option_kind "rl", clip_weights_used False), for ``experiments.report``.
    Raises:
      checkpoints.CheckpointError: no or a corrupt checkpoint, or no results.json.
      ValueError: n_additional or task settings with a Task object, n_additional on a clean task.
    """
    root, saved = hclm_config.saved_results(run_dir, "RoManNet")
    config = config_from_checkpoint(root)
    if task_name is None:
        task_name = saved["task"]
    # the run's own task settings (e.g. the pile layout), n_additional, the extra ones
    task, name, n_cubes, settings = hclm_config.evaluation_task(task_name, config, n_additional,
                                                                task_settings)
    b = int(batch_size or config.num_envs)
    run_cfg = dataclasses.replace(config, num_envs=b, task_settings=(), replay=dataclasses.replace(
        config.replay, buffer_size=max(config.replay.buffer_size, b)))
    rt = Runtime(task, run_cfg)
    mgr = checkpoints.CheckpointManager(root, None, metric=BEST_METRIC)
    tree, meta = mgr.restore(abstract_checkpoint(config), step)
    params = jax.tree_util.tree_map(jnp.asarray, tree["train_state"].params)
    split_seeds = (seeds_lib.test_seeds if split == "test" else seeds_lib.validation_seeds)(episodes)
    run_key = jax.random.PRNGKey(config.seed)
    ev = evaluate(rt, params, split_seeds, jax.random.fold_in(run_key, 4))
    labels = {k: saved.get(k) for k in ("preset", "scale", "pick_place_option_kind",
                                        "clip_weights_used", "pick_place_option")}
    return {"task": name, "trained_on": saved["task"], "method": METHOD,
            "task_settings": list(settings), "n_additional": n_cubes,
            "epoch": int(meta["step"]), "batch_size": b, **labels, **ev}


def run_romannet(task_name: str | Task, config: RoManNetRunConfig, run_dir: str | os.PathLike,
                 resume: bool = False, *, validation_seeds=None, test_seeds=None) -> dict:
    """Train RoManNet on ``task_name`` (a cluttered task), test the best checkpoint, write
    ``run_dir/results.json`` (returned). Existing checkpoints or results without ``resume``
    are an error (nothing is overwritten)."""
    from hclm_jax import runtime as runtime_lib

    t_start = time.perf_counter()
    task_obj, task_name = hclm_config.task_object(task_name, config)
    run_dir = Path(run_dir)
    results_path = checkpoints.results_path(run_dir, resume, RESULTS_FILE)
    mgr = checkpoints.CheckpointManager(run_dir / "checkpoints",
                                        {"task": task_name, **config.checkpoint_config()},
                                        metric=BEST_METRIC)
    latest = mgr.latest_step()
    if latest is not None and not resume:
        raise checkpoints.CheckpointError(
            f"{mgr.root} already holds checkpoints (latest epoch {latest}); pass resume=True "
            "(--resume) to continue, or choose another run directory")
    rt = Runtime(task_obj if task_obj is not None else task_name, config)
    b = config.num_envs
    if latest is not None:
        tree, _ = mgr.restore(abstract_checkpoint(config), "latest")
        (train_state, epoch, run_key, episodes_started, env_steps,
         updates) = checkpoints.unpack_run_tree(tree)
        resumed_from = epoch
    else:
        run_key = jax.random.PRNGKey(config.seed)
        train_state = ru.init_train_state(jax.random.fold_in(run_key, 0), config.algo)
        epoch = episodes_started = env_steps = updates = 0
        resumed_from = None
    val_seeds = (seeds_lib.validation_seeds(config.validation_episodes) if validation_seeds is None
                 else np.asarray(validation_seeds, np.int64))
    tst_seeds = (seeds_lib.test_seeds(config.test_episodes) if test_seeds is None
                 else np.asarray(test_seeds, np.int64))
    metrics_lib.rewind(run_dir, epoch)
    writer = metrics_lib.MetricsWriter(run_dir, metrics_lib.last_wall_time(run_dir))
    k_act, k_upd = jax.random.fold_in(run_key, 1), jax.random.fold_in(run_key, 2)
    replay_state = rt.buffer.init()
    fresh = FreshWorlds(rt.reset, b, rt.select)
    state = None
    stopped_by_time_budget = False
    r = config.replay
    n_updates = config.updates_per_step * b
    metrics_lib.status(f"RoManNet on {task_name}: epochs {epoch + 1}..{config.epochs} of "
                       f"{config.episodes_per_epoch} episodes, {b} worlds")
    while epoch < config.epochs:
        t_epoch = time.perf_counter()
        if state is None:
            state = fresh.fill(np.ones(b, bool), None, episodes_started)
            episodes_started += b
        finished = {"success": [], "length": []}
        sums = {}
        n_upd = n_push = n_random = n_failed = steps_epoch = 0
        while len(finished["success"]) < config.episodes_per_epoch:
            interrupts.check()
            frac = len(finished["success"]) / config.episodes_per_epoch
            beta = r.beta_start + (r.beta_end - r.beta_start) * min((epoch + frac) / config.epochs,
                                                                    1.0)
            keys = jax.random.split(jax.random.fold_in(k_act, env_steps), b)
            action, rec = rt.act(train_state.params, keys, state, train_state.lae.epsilon)
            new, info = rt.step(state, action)
            failed = info["physics_failed"]
            rgb_t, height_t = rt.view(new.obs.rgb, new.obs.height)
            rew = rt.tpg(action.primitive, rec["height"], height_t, info["picked"],
                         state.progress, new.progress, info["task_failed"])
            items = {"rgb_tm1": rec["rgb"], "height_tm1": rec["height"], "rgb_t": rgb_t,
                     "height_t": height_t, "is_push": action.primitive == PUSH,
                     **{k: rec[k] for k in ("push_k", "push_u", "push_v", "pick_u", "pick_v",
                                            "place_k", "place_u", "place_v")},
                     "r_push": rew.push, "r_pick": rew.pick, "r_place": rew.place,
                     "done_t": new.success | info["task_failed"] | failed}
            replay_state = rt.store(replay_state, items, failed)
            losses = []
            if bool(rt.can_update(replay_state)):
                for i in range(n_updates):
                    train_state, replay_state, m = rt.update(
                        train_state, replay_state, jax.random.fold_in(k_upd, env_steps * n_updates + i),
                        jnp.float32(beta))
                    losses.append(m["train/loss"])
                    for k, v in m.items():
                        sums[k] = sums.get(k, 0.0) + v
                n_upd += n_updates
            if losses:
                lae = rt.lae(train_state.lae, jnp.stack(losses), jnp.ones(len(losses), bool))
                train_state = train_state.replace(lae=lae)
            env_steps += 1
            steps_epoch += 1
            prim = np.asarray(action.primitive)
            n_push += int((prim == PUSH).sum())
            n_random += int(np.asarray(rec["is_random"]).sum())
            n_failed += int(np.asarray(failed).sum())
            done = np.asarray(new.done)
            if done.any():
                succ, length, failed_np = (np.asarray(new.success), np.asarray(new.steps),
                                           np.asarray(failed))
                for i in np.nonzero(done)[0]:
                    finished["success"].append(bool(succ[i]) and not failed_np[i])
                    finished["length"].append(int(length[i]))
                state = fresh.fill(done, new, episodes_started)
                episodes_started += int(done.sum())
            else:
                state = new
        train_wall = time.perf_counter() - t_epoch
        n_steps = steps_epoch * b
        record = {"epoch": epoch + 1, "train/episodes": len(finished["success"]),
                  "train/success_rate": float(np.mean(finished["success"])),
                  "train/mean_episode_length": float(np.mean(finished["length"])),
                  "train/push_fraction_acted": n_push / max(n_steps, 1),
                  "train/random_fraction": n_random / max(n_steps, 1),
                  "train/physics_failures": n_failed, "train/env_steps": n_steps,
                  "train/env_steps_per_s": n_steps / max(train_wall, 1e-9),
                  "train/updates": n_upd, "train/epsilon_lae": float(train_state.lae.epsilon),
                  "train/replay_size": int(replay_state.size), "train/wall_s": train_wall}
        record.update({k: float(v) / max(n_upd, 1) for k, v in jax.device_get(sums).items()})
        updates += n_upd
        epoch += 1
        ev = evaluate(rt, train_state.params, val_seeds, jax.random.fold_in(run_key, 3))
        metrics_lib.status(f"RoManNet epoch {epoch}/{config.epochs}: train success "
                           f"{record['train/success_rate']:.2f}, {n_upd} updates, LAE epsilon "
                           f"{record['train/epsilon_lae']:.3f}; validation success "
                           f"{ev['success_rate']:.2f}")
        record.update(_eval_metrics("eval", ev))
        writer.write(epoch, record)
        mgr.save(epoch, checkpoints.run_tree(train_state, epoch, run_key, episodes_started, env_steps,
                                   updates), {k: v for k, v in record.items()
                                              if k.startswith("eval/")})
        if config.time_budget_s > 0 and time.perf_counter() - t_start > config.time_budget_s:
            stopped_by_time_budget = epoch < config.epochs
            break
    best = mgr.best_step()
    tree, meta = mgr.restore(abstract_checkpoint(config), "best")
    best_params = jax.tree_util.tree_map(jnp.asarray, tree["train_state"].params)
    test = evaluate(rt, best_params, tst_seeds, jax.random.fold_in(run_key, 4))
    writer.write(epoch, _eval_metrics("test", test))
    n = test["episodes"]
    results = {
        "task": task_name, "method": METHOD, "preset": config.preset,
        "task_settings": list(config.task_settings),
        "scale": presets.scale_of(config.preset), "pick_place_option_kind": "rl",
        "test_success_rate": test["success_rate"],
        "test_mean_episode_length": test["mean_episode_length"], "test_episodes": n,
        "test_seeds": [int(s) for s in tst_seeds], "test_success": test["success"],
        "test_length": test["length"], "validation_seeds": [int(s) for s in val_seeds],
        "train_seeds": {"first": 0, "count": int(episodes_started),
                        "rule": "seeds.train_seeds(count): even seeds 0, 2, ..."},
        "best_epoch": int(best),
        "best_validation_success_rate": meta.get("metrics", {}).get(BEST_METRIC),
        "epochs": int(epoch), "stopped_by_time_budget": stopped_by_time_budget,
        "env_steps": int(env_steps) * b, "updates": int(updates),
        "resumed_from_epoch": resumed_from, "clip_weights_used": False,
        "pick_place_option": "RoManNet's pick and place GR-ConvNets, trained by RL",
        "obs_stride": config.obs_stride, "device": runtime_lib.device_description(),
        "config": checkpoints.to_jsonable(config),
        "summary": (f"{METHOD} ({config.preset} preset) " + (
            "was not tested" if not n else
            f"solved {round(test['success_rate'] * n)} of {n} {task_name} test episodes (mean "
            f"length {test['mean_episode_length']:.2f})") + "."),
    }
    results.update(metrics_lib.timing_fields(time.perf_counter() - t_start, writer.wall_time()))
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoints.write_json(results_path, results)
    return results
