"""Batched episodes of a policy: oracle demos now, evaluation of learned policies later.

A **policy** is a pure function of one world, ``policy(key, state) -> (Action, valid)``: ``key``
a PRNG key, ``state`` an ``EnvState`` without batch axis, ``valid`` a bool [] that is False when
the policy refuses to act (an oracle that sees no target). ``run_episodes`` vmaps and jits it;
``oracle_policy(env)`` wraps the task's scripted oracle as one.

How a batch of episodes runs (``run_episodes``, through ``episode_loop``, the one loop that
``hrl_eval.evaluate`` runs too):

- Seeds are cut into batches of ``batch_size``; the last batch is padded with copies of its last
  seed (so one compiled program serves every batch) and the copies are dropped.
- Keys: ``PRNGKey(seed)`` is split into a reset key and a policy key; step t's policy key is
  ``fold_in(policy_key, t)``. An episode depends on its seed only, never on its batch-mates or
  the batch size.
- A Python loop over steps calls the jitted, vmapped policy, then one jitted, vmapped step. It
  stops when every env of the batch has ended, or after ``max_steps`` (the task's if None).
- **Masking**: an env is *active* at step t if it is not done and its policy said valid. Every env
  of the batch is stepped (vmap computes them all anyway), but an inactive env keeps its old state
  (``jnp.where`` over the whole state), so a finished episode's final state, step count and
  progress never change after it ended. An invalid policy output ends the episode, as a failure
  unless it had already succeeded; that step is not executed and not recorded.
- Policy and step are two jitted programs, so every policy shares the one compiled step.
- The compiled functions are cached per ``Env`` object (on the object) and for its last 4
  policy functions: build the env and the policy once and reuse them across calls. For learned
  policies pass the weights as ``params`` (the policy is then ``policy(params, key, state)``):
  new weights then reuse the compiled policy instead of compiling a new closure.

Per-step records (``record=True``), one ``EpisodeRecord`` per episode with T executed steps:
``rgb`` uint8 [T, 320, 160, 3] and ``height`` float16 [T, 320, 160] observed *before* the action,
``primitive``/``rot`` int32 [T], ``p0``/``p1`` int32 [T, 2], and the step's outcome ``reward``,
``progress`` float32 [T] and ``done`` bool [T] (after the action).
"""
from __future__ import annotations

import collections
import dataclasses
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import sharding
from hclm_jax import workspace as ws
from hclm_jax.env.env import PICK_PLACE, Action, Env, EnvState
from hclm_jax.training import interrupts
from hclm_jax.training import seeds as seeds_lib

Policy = Callable[[jax.Array, EnvState], tuple[Action, jax.Array]]


def oracle_policy(env: Env) -> Policy:
    """The task's oracle as a policy: pick&place at the oracle's pixels, valid = it saw a target.

    The returned function is cached per env, so repeated calls reuse its compiled program.
    """
    cached = env.__dict__.get(_ORACLE_ATTR)
    if cached is not None:
        return cached
    task, scene = env.task, env.scene

    def policy(key: jax.Array, state: EnvState) -> tuple[Action, jax.Array]:
        a = task.oracle(key, scene, state.pstate, state.fields, state.obs, state.goal)
        action = Action(
            primitive=jnp.int32(PICK_PLACE), p0=jnp.asarray(a.p0, jnp.int32),
            p1=jnp.asarray(a.p1, jnp.int32), rot=jnp.asarray(a.rot, jnp.int32),
        )
        return action, jnp.asarray(a.valid, bool)

    env.__dict__[_ORACLE_ATTR] = policy
    return policy


# Per-env caches live on the env object (they die with it; a WeakKeyDictionary would keep the env
# alive through its own values, which reference it).
_ORACLE_ATTR = "_rollout_oracle_policy"
_COMPILED_ATTR = "_rollout_compiled"
_POLICY_CACHE_SIZE = 4


@dataclasses.dataclass(frozen=True)
class EpisodeRecord:
    """The executed steps of one episode (T = ``length``); arrays are NumPy, see module docstring."""

    seed: int
    success: bool
    length: int
    final_progress: float
    rgb: np.ndarray  # uint8 [T, 320, 160, 3]
    height: np.ndarray  # float16 [T, 320, 160]
    primitive: np.ndarray  # int32 [T]
    p0: np.ndarray  # int32 [T, 2]
    p1: np.ndarray  # int32 [T, 2]
    rot: np.ndarray  # int32 [T]
    reward: np.ndarray  # float32 [T]
    progress: np.ndarray  # float32 [T]
    done: np.ndarray  # bool [T]


@dataclasses.dataclass(frozen=True)
class RolloutResult:
    """Per-episode outcomes of ``run_episodes`` (N episodes, in the order of ``seeds``).

    Attributes:
      seeds: int64 [N].
      success: bool [N], progress passed the env's success threshold.
      length: int32 [N], executed steps (the env's step counter of the final state).
      final_progress: float32 [N].
      ended_invalid: bool [N], the policy refused to act before the episode was done.
      episodes: one ``EpisodeRecord`` per episode if ``record``, else None.
      wall_s: seconds spent (compilation included).
      env_steps: executed (active) env steps over all episodes.
    """

    seeds: np.ndarray
    success: np.ndarray
    length: np.ndarray
    final_progress: np.ndarray
    ended_invalid: np.ndarray
    episodes: list[EpisodeRecord] | None
    wall_s: float
    env_steps: int

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success)) if len(self.success) else float("nan")


def episode_keys(seeds) -> tuple[jax.Array, jax.Array]:
    """(reset keys [n, 2], policy keys [n, 2]) of episodes ``seeds``: ``split(PRNGKey(seed))``."""
    k = jax.vmap(jax.random.split)(seeds_lib.keys(seeds))
    return k[:, 0], k[:, 1]


def select_worlds(mask: jax.Array, new, old):
    """Per env of a batch: ``new`` where ``mask`` [B] else ``old`` (pytrees with leading [B])."""

    def pick(n, o):
        m = mask.reshape(mask.shape + (1,) * (n.ndim - 1))
        return jnp.where(m, n, o)

    return jax.tree.map(pick, new, old)


class _Compiled:
    """Jitted, vmapped reset / masked step of one env, and jitted policies."""

    def __init__(self, env: Env):
        self.env = env
        self._reset = jax.jit(jax.vmap(env.reset))
        self._step = jax.jit(self._masked_step)
        # The last few policies only: a closure over one agent's weights should not be kept
        # alive by the cache for the life of the env.
        self._policies: collections.OrderedDict = collections.OrderedDict()

    def _masked_step(self, state: EnvState, action: Action, active: jax.Array) -> EnvState:
        new = jax.vmap(self.env.step)(state, action)
        if set(new.info) != set(state.info):
            raise ValueError(
                "Env.reset and Env.step give info dicts with different keys (reset lacks "
                f"{sorted(set(new.info) - set(state.info))}, step lacks "
                f"{sorted(set(state.info) - set(new.info))}); masked rollouts need one structure"
            )
        return select_worlds(active, new, state)

    def reset(self, keys: jax.Array) -> EnvState:
        return self._reset(sharding.shard_worlds(keys))  # worlds split over the devices

    def policy(self, policy, with_params: bool):
        """Jitted ``(params, keys [B], t, state [B]) -> (Action [B], valid [B])``."""
        key = (policy, with_params)
        fn = self._policies.get(key)
        if fn is None:
            if with_params:
                one = lambda p, k, t, s: policy(p, jax.random.fold_in(k, t), s)
            else:
                one = lambda p, k, t, s: policy(jax.random.fold_in(k, t), s)
            fn = self._policies[key] = jax.jit(jax.vmap(one, in_axes=(None, 0, None, 0)))
            while len(self._policies) > _POLICY_CACHE_SIZE:
                self._policies.popitem(last=False)
        self._policies.move_to_end(key)
        return fn

    def step(self, state: EnvState, action: Action, active: jax.Array) -> EnvState:
        return self._step(state, action, active)


def _compiled_for(env: Env) -> _Compiled:
    c = env.__dict__.get(_COMPILED_ATTR)
    if c is None:
        c = env.__dict__[_COMPILED_ATTR] = _Compiled(env)
    return c


def _seed_array(seeds, batch_size: int) -> np.ndarray:
    """``seeds`` as int64 [N]; ValueError unless ``batch_size`` >= 1."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    return np.asarray(seeds, dtype=np.int64).reshape(-1)


def episode_loop(seeds, batch_size: int, max_steps: int, reset: Callable, act: Callable,
                 step: Callable, on_step: Callable | None = None,
                 on_batch: Callable | None = None) -> int:
    """The one batched episode loop of every evaluation, demo collection and baseline
    (``run_episodes``, ``hrl_eval.evaluate``): chunks, padding, reset, steps, masks, interrupts.

    Seeds [N] are cut into batches of B = ``batch_size``, the last padded with copies of its last
    seed (one compiled program serves every batch); the copies never act. A world is *ended* once
    its state is done, a padding copy, or its policy refused to act; it is *active* at step t if
    not ended and its policy's ``valid`` is True. A batch stops when every world has ended, no
    world is active, or after ``max_steps`` steps. ``interrupts.check()`` runs once per step.

    Args:
      seeds: int64 [N] episode seeds.
      batch_size: B >= 1.
      max_steps: cap on the steps of a batch.
      reset: ``reset(lo, batch) -> (state, ctx)``: ``batch`` int64 [B], the seeds of the batch
        that starts at ``seeds[lo]``; ``state`` a batched env state (``done`` bool [B]); ``ctx``
        what ``act`` needs (e.g. policy keys [B, 2]).
      act: ``act(ctx, state, t) -> (action [B], valid, aux)``: ``valid`` bool [B] (NumPy) or None
        (every world acts); ``aux`` goes to ``on_step``.
      step: ``step(state, action, active) -> (new, info)``: ``active`` bool [B] (NumPy); ``new``
        the stepped state where active, the old one elsewhere; ``info`` goes to ``on_step``.
      on_step: ``on_step(state, action, aux, new, info, active)`` after every executed step.
      on_batch: ``on_batch(lo, n, state, invalid)`` after every batch: ``n`` real worlds (the
        first n of B), ``state`` the final state [B], ``invalid`` bool [B] the worlds whose policy
        refused to act before they were done.
    Returns:
      env_steps: executed (active) steps of real worlds over all batches.
    """
    seeds = _seed_array(seeds, batch_size)
    env_steps = 0
    for lo in range(0, len(seeds), batch_size):
        chunk = seeds[lo:lo + batch_size]
        n = len(chunk)
        batch = np.concatenate([chunk, np.full(batch_size - n, chunk[-1], np.int64)])
        state, ctx = reset(lo, batch)
        ended = np.zeros(batch_size, bool)
        ended[n:] = True  # padding copies never act
        invalid = np.zeros(batch_size, bool)
        for t in range(max_steps):
            interrupts.check()  # SIGTERM / Ctrl-C stop the run here (experiments.train)
            ended |= sharding.to_host(state.done)
            if ended.all():
                break
            action, valid, aux = act(ctx, state, t)
            if valid is None:
                active = ~ended
            else:
                invalid |= ~ended & ~valid
                active = ~ended & valid
                ended |= ~valid
                if not active.any():
                    break
            new, info = step(state, action, active)
            if on_step is not None:
                on_step(state, action, aux, new, info, active)
            env_steps += int(active[:n].sum())
            state = new
        if on_batch is not None:
            on_batch(lo, n, state, invalid)
    return env_steps


def run_episodes(env: Env, policy, seeds: Sequence[int], batch_size: int, record: bool = False,
                 progress_bar: bool = False, max_steps: int | None = None,
                 params=None) -> RolloutResult:
    """Run one episode per seed, ``batch_size`` envs at a time (``episode_loop``; see the module
    docstring).

    Args:
      env: the environment (its task's ``max_steps`` ends episodes).
      policy: ``policy(key, state) -> (Action, valid)`` for one world.
      seeds: episode seeds (``hclm_jax.training.seeds``).
      batch_size: envs per compiled batch (>= 1).
      record: keep per-step observations and actions (``RolloutResult.episodes``).
      progress_bar: show a tqdm bar over episodes.
      max_steps: cap on the steps of the loop (default: the task's ``max_steps``); episodes still
        running at the cap end there, unsuccessful unless their progress says otherwise.
      params: if not None, ``policy`` is ``policy(params, key, state)`` and ``params`` (any
        pytree, e.g. network weights) is an argument of its compiled program, so evaluating new
        weights with the same policy function does not recompile.
    """
    seeds = _seed_array(seeds, batch_size)
    max_steps = int(env.task.max_steps if max_steps is None else max_steps)
    comp = _compiled_for(env)
    pol = comp.policy(policy, params is not None)
    if params is not None:
        params = sharding.replicate(params)  # beside worlds split over the devices
    t0 = time.perf_counter()
    out = {k: [] for k in ("success", "length", "final_progress", "ended_invalid")}
    episodes: list[EpisodeRecord] | None = [] if record else None
    steps: list[dict] = []  # the current batch's host steps (record only)
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm  # lazy: only runs that draw a bar pay for its import

        bar = tqdm(total=len(seeds), desc="episodes", unit="ep")

    def reset(lo, batch):
        reset_keys, policy_keys = episode_keys(batch)
        return comp.reset(reset_keys), sharding.shard_worlds(policy_keys)

    def act(policy_keys, state, t):
        action, valid = pol(params, policy_keys, np.int32(t), state)
        return action, sharding.to_host(valid), None

    def step(state, action, active):
        return comp.step(state, action, sharding.shard_worlds(active)), None

    def on_step(state, action, _aux, new, _info, active):
        steps.append(_host_step(state, action, new, active))

    def on_batch(lo, n, state, invalid):
        final = sharding.to_host({"success": state.success, "steps": state.steps,
                                  "progress": state.progress})
        success = final["success"][:n]
        out["success"].append(success)
        out["length"].append(final["steps"][:n].astype(np.int32))
        out["final_progress"].append(final["progress"][:n].astype(np.float32))
        out["ended_invalid"].append(invalid[:n] & ~success)
        if record:
            for b in range(n):
                episodes.append(_episode(int(seeds[lo + b]), b, steps, out,
                                         batch_index=len(out["success"]) - 1))
            steps.clear()
        if bar is not None:
            bar.update(n)

    env_steps = episode_loop(seeds, batch_size, max_steps, reset, act, step,
                             on_step if record else None, on_batch)
    if bar is not None:
        bar.close()
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
    return RolloutResult(
        seeds=seeds, success=cat["success"].astype(bool), length=cat["length"].astype(np.int32),
        final_progress=cat["final_progress"].astype(np.float32),
        ended_invalid=cat["ended_invalid"].astype(bool), episodes=episodes,
        wall_s=time.perf_counter() - t0, env_steps=env_steps,
    )


def run_oracle_episodes(env: Env, seeds: Sequence[int], batch_size: int, record: bool = False,
                        progress_bar: bool = False, max_steps: int | None = None) -> RolloutResult:
    """``run_episodes`` with the task's oracle (``oracle_policy(env)``)."""
    return run_episodes(env, oracle_policy(env), seeds, batch_size, record, progress_bar, max_steps)


def _host_step(state: EnvState, action: Action, new: EnvState, active: np.ndarray) -> dict:
    """One step of a batch on the host: observation before, action, outcome after."""
    h = sharding.to_host({"rgb": state.obs.rgb, "height": state.obs.height,
                          "primitive": action.primitive, "p0": action.p0, "p1": action.p1,
                          "rot": action.rot, "reward": new.reward, "progress": new.progress,
                          "done": new.done})
    return {
        "active": active,
        "rgb": np.asarray(h["rgb"], np.uint8),
        "height": np.asarray(h["height"]).astype(np.float16),
        "primitive": np.asarray(h["primitive"], np.int32),
        "p0": np.asarray(h["p0"], np.int32),
        "p1": np.asarray(h["p1"], np.int32),
        "rot": np.asarray(h["rot"], np.int32),
        "reward": np.asarray(h["reward"], np.float32),
        "progress": np.asarray(h["progress"], np.float32),
        "done": np.asarray(h["done"], bool),
    }


_STEP_FIELDS = ("rgb", "height", "primitive", "p0", "p1", "rot", "reward", "progress", "done")


def _episode(seed: int, b: int, steps: list[dict], out: dict, batch_index: int) -> EpisodeRecord:
    """Env ``b``'s executed steps of a batch as an ``EpisodeRecord``."""
    rows = [s for s in steps if s["active"][b]]
    fields = {}
    for k in _STEP_FIELDS:
        if rows:
            fields[k] = np.stack([s[k][b] for s in rows])
        else:
            like = steps[0][k][b] if steps else _EMPTY[k]
            fields[k] = np.zeros((0,) + np.shape(like), np.asarray(like).dtype)
    return EpisodeRecord(
        seed=seed, success=bool(out["success"][batch_index][b]), length=int(out["length"][batch_index][b]),
        final_progress=float(out["final_progress"][batch_index][b]), **fields,
    )


_EMPTY = {
    "rgb": np.zeros(ws.IMAGE_SHAPE + (3,), np.uint8), "height": np.zeros(ws.IMAGE_SHAPE, np.float16),
    "primitive": np.int32(0), "p0": np.zeros(2, np.int32), "p1": np.zeros(2, np.int32),
    "rot": np.int32(0), "reward": np.float32(0), "progress": np.float32(0), "done": np.bool_(False),
}
