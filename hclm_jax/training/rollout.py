"""Batched episodes of a policy: oracle demos now, evaluation of learned policies later.

A **policy** is a pure function of one world, ``policy(key, state) -> (Action, valid)``: ``key``
a PRNG key, ``state`` an ``EnvState`` without batch axis, ``valid`` a bool [] that is False when
the policy refuses to act (an oracle that sees no target). ``run_episodes`` vmaps and jits it;
``oracle_policy(env)`` wraps the task's scripted oracle as one.

How episodes run (``run_episodes``, through ``episode_loop``, the one loop that
``hrl_eval.evaluate`` and ``romannet_train.evaluate`` run too):

- ``batch_size`` worlds are stepped at once. Each runs one episode after another: a world whose
  episode ended starts the next episode not yet begun (in seed order) at the next step, so no
  world steps a finished episode while episodes remain (**per-world refill**; before session
  14 a batch of B episodes ran until its longest episode ended). Reset states come in pools of
  B seeds (one batched reset per B episodes; the last pool padded with copies of its last seed,
  which never run, so one compiled reset serves every pool).
- Keys: ``PRNGKey(seed)`` is split into a reset key and a policy key; step t of the episode uses
  ``fold_in(policy_key, t)``. An episode depends on its seed only, never on its world, its
  batch-mates or the batch size.
- A Python loop over steps calls the jitted, vmapped policy, then one jitted, vmapped step. It
  stops when every episode has ended; an episode ends when done, or after ``max_steps`` (the
  task's if None).
- **Masking**: a world is *active* at a step if its episode has not ended and its policy said
  valid. Every world of the batch is computed (vmap computes them all anyway), but an inactive
  world keeps its old state (``jnp.where`` over the whole state), so an ended episode's final
  state, step count and progress never change before its world is refilled. An invalid policy
  output ends the episode, as a failure unless it had already succeeded; that step is not
  executed and not recorded.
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
      batched_steps: batched env steps (calls of the vmapped step); ``env_steps /
        (batched_steps * batch_size)`` is the share of stepped worlds that ran an episode.
    """

    seeds: np.ndarray
    success: np.ndarray
    length: np.ndarray
    final_progress: np.ndarray
    ended_invalid: np.ndarray
    episodes: list[EpisodeRecord] | None
    wall_s: float
    env_steps: int
    batched_steps: int = 0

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
        self._reset = jax.jit(sharding.map_worlds(env.reset))
        self._step = jax.jit(self._masked_step)
        # The last few policies only: a closure over one agent's weights should not be kept
        # alive by the cache for the life of the env.
        self._policies: collections.OrderedDict = collections.OrderedDict()

    def _masked_step(self, state: EnvState, action: Action, active: jax.Array) -> EnvState:
        new = sharding.map_worlds(self.env.step)(state, action)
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
        """Jitted ``(params, keys [B], t [B], state [B]) -> (Action [B], valid [B])``: world
        b's key at its episode's step t[b] is ``fold_in(keys[b], t[b])``."""
        key = (policy, with_params)
        fn = self._policies.get(key)
        if fn is None:
            if with_params:
                one = lambda p, k, t, s: policy(p, jax.random.fold_in(k, t), s)
            else:
                one = lambda p, k, t, s: policy(jax.random.fold_in(k, t), s)
            fn = self._policies[key] = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))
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


@jax.jit
def take_worlds(state, pool, src: jax.Array, mask: jax.Array):
    """Worlds ``mask`` [B] of ``state`` replaced by worlds ``src`` [B] (int) of ``pool`` (pytrees
    with a leading world axis; ``pool``'s may differ from B): how ``episode_loop`` starts new
    episodes in the worlds whose episodes ended."""
    return select_worlds(mask, jax.tree.map(lambda p: p[src], pool), state)


def episode_loop(seeds, batch_size: int, max_steps: int, reset: Callable, act: Callable,
                 step: Callable, on_step: Callable | None = None,
                 on_end: Callable | None = None, take: Callable = take_worlds) -> int:
    """The one batched episode loop of every evaluation, demo collection and baseline
    (``run_episodes``, ``hrl_eval.evaluate``, ``romannet_train.evaluate``): B worlds, each
    running one episode after another, resets, masks, interrupts.

    **Per-world refill** (issue 12 item 4): a world whose episode has ended starts the next
    episode not yet begun at its next step, so no world steps a finished episode while episodes
    remain (before session 14 a batch of B episodes stepped until its longest one ended). The
    reset states come in pools of B: ``reset`` of the next B seeds (the last pool padded with
    copies of its last seed, so one compiled reset serves every pool; the copies never run), one
    pool at a time as the episodes consume it, so N episodes cost ceil(N / B) batched resets as
    before. Episodes start in seed order; which world runs an episode never changes what it
    does when ``act`` and ``step`` treat worlds independently (a world's policy key comes from its
    own seed, ``run_episodes``), so results do not depend on B.

    An episode *ends* when its state is done (also at its reset), its policy refused to act
    (``valid`` False: that step is not executed), or after ``max_steps`` executed steps. A world
    is *active* at a step if its episode has not ended and its policy's ``valid`` is True; only
    active worlds are stepped (``step`` keeps the others). The loop stops when every episode
    has ended. ``interrupts.check()`` runs once per step.

    Args:
      seeds: int64 [N] episode seeds.
      batch_size: B >= 1, the worlds stepped at once.
      max_steps: cap on the executed steps of an episode.
      reset: ``reset(batch) -> (state, ctx)``: ``batch`` int64 [B], seeds of a pool; ``state``
        a batched env state (``done`` bool [B]); ``ctx`` a pytree with a leading [B] axis (or
        None) of what ``act`` needs per world (e.g. policy keys [B, 2]); both are moved into the
        worlds by ``take``.
      act: ``act(ctx, state, t) -> (action [B], valid, aux)``: ``t`` int32 [B] (NumPy), each
        world's step in its episode; ``valid`` bool [B] (NumPy) or None (every world acts);
        ``aux`` goes to ``on_step``.
      step: ``step(state, action, active) -> (new, info)``: ``active`` bool [B] (NumPy); ``new``
        the stepped state where active, the old one elsewhere; ``info`` goes to ``on_step``.
      on_step: ``on_step(state, action, aux, new, info, active)`` after every executed step.
      on_end: ``on_end(episodes, worlds, state, invalid)`` before ended episodes' worlds are
        refilled: ``episodes`` int [k] their indices into ``seeds``, ``worlds`` int [k] their
        worlds in the batch, ``state`` the batched state holding their final states, ``invalid``
        bool [k] whose policy refused to act before they were done.
      take: ``take(state, pool, src, mask)`` (``take_worlds``).
    Returns:
      env_steps: executed (active) steps over all episodes.
    """
    seeds = _seed_array(seeds, batch_size)
    n_total, b = len(seeds), batch_size
    if n_total == 0:
        return 0

    def draw(first):
        chunk = seeds[first:first + b]
        state, ctx = reset(np.concatenate([chunk, np.full(b - len(chunk), chunk[-1], np.int64)]))
        return state, ctx, first, len(chunk)

    state, ctx, pool_first, pool_n = draw(0)
    pool_state, pool_ctx = state, ctx
    pool_pos = pool_n  # the first pool is the batch itself
    episode = np.full(b, -1, np.int64)  # the episode each world runs; -1: none left (idle)
    episode[:pool_n] = np.arange(pool_n)
    t = np.zeros(b, np.int32)
    invalid = np.zeros(b, bool)
    env_steps = 0
    while True:
        interrupts.check()  # SIGTERM / Ctrl-C stop the run here (experiments.train)
        live = episode >= 0
        ended = live & (sharding.to_host(state.done) | invalid | (t >= max_steps))
        if ended.any():
            worlds = np.nonzero(ended)[0]
            if on_end is not None:
                on_end(episode[worlds], worlds, state, invalid[worlds])
            episode[worlds] = -1
            while len(worlds) and (pool_pos < pool_n or pool_first + pool_n < n_total):
                if pool_pos == pool_n:  # the pool is used up: the next B seeds
                    pool_state, pool_ctx, pool_first, pool_n = draw(pool_first + pool_n)
                    pool_pos = 0
                k = min(len(worlds), pool_n - pool_pos)
                here, worlds = worlds[:k], worlds[k:]
                src = np.zeros(b, np.int32)
                src[here] = np.arange(pool_pos, pool_pos + k)
                mask = np.zeros(b, bool)
                mask[here] = True
                state = take(state, pool_state, src, mask)
                ctx = take(ctx, pool_ctx, src, mask)
                episode[here] = pool_first + src[here]
                t[here], invalid[here] = 0, False
                pool_pos += k
            continue  # new worlds may be done at their reset
        if not live.any():
            break
        action, valid, aux = act(ctx, state, t.copy())
        if valid is None:
            active = live
        else:
            invalid |= live & ~valid
            active = live & valid
            if not active.any():
                continue  # every running episode refused: they end above
        new, info = step(state, action, active)
        if on_step is not None:
            on_step(state, action, aux, new, info, active)
        env_steps += int(active.sum())
        t += active
        state = new
    return env_steps


def run_episodes(env: Env, policy, seeds: Sequence[int], batch_size: int, record: bool = False,
                 progress_bar: bool = False, max_steps: int | None = None,
                 params=None) -> RolloutResult:
    """Run one episode per seed, ``batch_size`` envs at a time (``episode_loop``, which starts
    the next episode in a world as soon as its episode ends; see the module docstring).

    Args:
      env: the environment (its task's ``max_steps`` ends episodes).
      policy: ``policy(key, state) -> (Action, valid)`` for one world.
      seeds: episode seeds (``hclm_jax.training.seeds``).
      batch_size: envs stepped at once (>= 1).
      record: keep per-step observations and actions (``RolloutResult.episodes``).
      progress_bar: show a tqdm bar over episodes.
      max_steps: cap on the steps of an episode (default: the task's ``max_steps``); episodes
        still running at the cap end there, unsuccessful unless their progress says otherwise.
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
    n = len(seeds)
    out = {"success": np.zeros(n, bool), "length": np.zeros(n, np.int32),
           "final_progress": np.zeros(n, np.float32), "ended_invalid": np.zeros(n, bool)}
    episodes: list[EpisodeRecord | None] | None = [None] * n if record else None
    rows: list[list[dict]] = [[] for _ in range(batch_size)]  # each world's steps (record only)
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm  # lazy: only runs that draw a bar pay for its import

        bar = tqdm(total=n, desc="episodes", unit="ep")

    def reset(batch):
        reset_keys, policy_keys = episode_keys(batch)
        return comp.reset(reset_keys), sharding.shard_worlds(policy_keys)

    def act(policy_keys, state, t):
        action, valid = pol(params, policy_keys, sharding.shard_worlds(t), state)
        return action, sharding.to_host(valid), None

    batched = [0]

    def step(state, action, active):
        batched[0] += 1
        return comp.step(state, action, sharding.shard_worlds(active)), None

    def on_step(state, action, _aux, new, _info, active):
        h = _host_step(state, action, new)
        for w in np.nonzero(active)[0]:
            rows[w].append({k: v[w] for k, v in h.items()})

    def on_end(eps, worlds, state, invalid):
        final = sharding.to_host({"success": state.success, "steps": state.steps,
                                  "progress": state.progress})
        out["success"][eps] = final["success"][worlds]
        out["length"][eps] = final["steps"][worlds]
        out["final_progress"][eps] = final["progress"][worlds]
        out["ended_invalid"][eps] = invalid & ~final["success"][worlds]
        if record:
            for e, w in zip(eps, worlds):
                episodes[e] = _episode(int(seeds[e]), rows[w], out, int(e))
                rows[w] = []
        if bar is not None:
            bar.update(len(eps))

    env_steps = episode_loop(seeds, batch_size, max_steps, reset, act, step,
                             on_step if record else None, on_end)
    if bar is not None:
        bar.close()
    return RolloutResult(
        seeds=seeds, success=out["success"], length=out["length"],
        final_progress=out["final_progress"], ended_invalid=out["ended_invalid"],
        episodes=episodes, wall_s=time.perf_counter() - t0, env_steps=env_steps,
        batched_steps=batched[0],
    )


def run_oracle_episodes(env: Env, seeds: Sequence[int], batch_size: int, record: bool = False,
                        progress_bar: bool = False, max_steps: int | None = None) -> RolloutResult:
    """``run_episodes`` with the task's oracle (``oracle_policy(env)``)."""
    return run_episodes(env, oracle_policy(env), seeds, batch_size, record, progress_bar, max_steps)


def _host_step(state: EnvState, action: Action, new: EnvState) -> dict:
    """One step of the batch on the host: observation before, action, outcome after."""
    h = sharding.to_host({"rgb": state.obs.rgb, "height": state.obs.height,
                          "primitive": action.primitive, "p0": action.p0, "p1": action.p1,
                          "rot": action.rot, "reward": new.reward, "progress": new.progress,
                          "done": new.done})
    return {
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


def _episode(seed: int, rows: list[dict], out: dict, index: int) -> EpisodeRecord:
    """An episode's executed steps (``rows``, one host step each) as an ``EpisodeRecord``."""
    fields = {}
    for k in _STEP_FIELDS:
        if rows:
            fields[k] = np.stack([r[k] for r in rows])
        else:
            like = _EMPTY[k]
            fields[k] = np.zeros((0,) + np.shape(like), np.asarray(like).dtype)
    return EpisodeRecord(
        seed=seed, success=bool(out["success"][index]), length=int(out["length"][index]),
        final_progress=float(out["final_progress"][index]), **fields,
    )


_EMPTY = {
    "rgb": np.zeros(ws.IMAGE_SHAPE + (3,), np.uint8), "height": np.zeros(ws.IMAGE_SHAPE, np.float16),
    "primitive": np.int32(0), "p0": np.zeros(2, np.int32), "p1": np.zeros(2, np.int32),
    "rot": np.int32(0), "reward": np.float32(0), "progress": np.float32(0), "done": np.bool_(False),
}
