"""The jitted pieces of an HCLM run and the runtime that holds them (``hrl_train``'s module
docstring describes one batched env step): DLAN's view of the heightmap, ``policy_step``, the
replay and ``store_and_update``, and ``_Runtime`` (the env, the option and every compiled piece,
built once per task and settings). ``hrl_train`` re-exports every name.
"""
from __future__ import annotations

import dataclasses
import functools
import logging
from typing import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import sharding, workspace
from hclm_jax.algorithms import hrl
from hclm_jax.algorithms.hrl import HRLBatch, HRLTrainConfig, HRLTrainState
from hclm_jax.algorithms.hrl_config import HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH
from hclm_jax.algorithms.replay import PrioritizedBuffer, make_prioritized_buffer
from hclm_jax.env import tasks
from hclm_jax.env.env import PICK_PLACE, PUSH, Action, BatchedEnv, Env, EnvConfig, EnvState
from hclm_jax.training import bc_policy  # the option's policy, not the BC trainer
from hclm_jax.training import checkpoints, rollout
from hclm_jax.training import seeds as seeds_lib

from hclm_jax.training.hclm_config import ORACLE, HCLMConfig, clean_task_name

Array = jax.Array
log = logging.getLogger(__name__)
PickPlacePolicy = Callable[[Array, EnvState], tuple[Action, Array]]
# (key, one world) -> (Action, valid, value [] float): an option that also rates its action
ValuedPickPlacePolicy = Callable[[Array, EnvState], tuple[Action, Array, Array]]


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
    With ``hrl.act_chunk > 0`` (not for "implicit-greedy") each network runs only on the worlds
    that use it (``_policy_step_chunked``); the executed actions are the same.

    Returns:
      (Action [B], record): ``a_high`` [B] executed high-level action, ``push_k/u/v`` [B] push in
      the push-map frame, ``is_random_push`` [B], ``fallback`` [B] (pick&place chosen but the
      option refused, so a push ran), ``rgb`` / ``height`` [B, h, w(, 3)] DLAN's view of o_tm1.
    """
    k_dlan, k_pp = jax.random.split(key)
    rgb, height = dlan_view(state.obs.rgb, state.obs.height, stride)
    x = workspace.network_input(rgb, height.astype(jnp.float32))
    mode, chunk = train_config.hrl.high_level, train_config.hrl.act_chunk
    if chunk and mode != "implicit-greedy":
        return _policy_step_chunked(train_config, stride, pick_place_policy, variables, k_dlan,
                                    k_pp, state, x, rgb, height, epsilon_high, epsilon_push)
    a = hrl.act(variables, k_dlan, x, epsilon_high, epsilon_push, train_config)
    b = x.shape[0]
    pp_keys = jax.random.split(k_pp, b)
    want_pp = a.high.action == HIGH_LEVEL_PICK_PLACE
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
    return _combine(do_pp, want_pp, pp, a.push, a.pixel, stride, rgb, height)


def _combine(do_pp, want_pp, pp: Action, push, pixel, stride: int, rgb, height
             ) -> tuple[Action, dict]:
    """``policy_step``'s executed actions and record from the option's and DLAN's choices."""
    push_p0 = dlan_to_env_pixel(pixel, stride)
    action = Action(
        primitive=jnp.where(do_pp, PICK_PLACE, PUSH).astype(jnp.int32),
        p0=jnp.where(do_pp[:, None], jnp.asarray(pp.p0, jnp.int32), push_p0),
        p1=jnp.where(do_pp[:, None], jnp.asarray(pp.p1, jnp.int32), 0),
        rot=jnp.where(do_pp, jnp.asarray(pp.rot, jnp.int32), push.k).astype(jnp.int32))
    record = {
        "a_high": jnp.where(do_pp, HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH).astype(jnp.int32),
        "push_k": push.k, "push_u": push.u, "push_v": push.v,
        "is_random_push": push.is_random, "fallback": want_pp & ~do_pp,
        "rgb": rgb, "height": height,
    }
    return action, record


def _policy_step_chunked(train_config: HRLTrainConfig, stride: int,
                         pick_place_policy: PickPlacePolicy, variables: dict, k_dlan: Array,
                         k_pp: Array, state: EnvState, x: Array, rgb: Array, height: Array,
                         epsilon_high: Array, epsilon_push: Array) -> tuple[Action, dict]:
    """``policy_step`` with ``hrl.act_chunk = N > 0``: each network only on the worlds that use
    it (``HRLConfig.act_chunk``), N worlds per pass, with ``hrl.act``'s random draws.

    1. DLAN's high level on every world (``hrl.act_high``), and whether each push explores;
    2. the option on the worlds that want pick&place (the high level's, or the step parity's
       with ``high_level="alternating"``);
    3. the push maps on the worlds that execute a greedy push: those that chose push, and
       those whose option refused (the fallback push), unless the push explores.
    """
    chunk = train_config.hrl.act_chunk
    high, push_random, _ = hrl.act_high(variables, k_dlan, x, epsilon_high, epsilon_push,
                                        train_config)
    pp_keys = jax.random.split(k_pp, x.shape[0])
    want_pp = (state.steps % 2 == 0 if train_config.hrl.high_level == "alternating"
               else high.action == HIGH_LEVEL_PICK_PLACE)
    pp, pp_valid = hrl.map_needed(jax.vmap(pick_place_policy), want_pp, (pp_keys, state), chunk)
    do_pp = want_pp & jnp.asarray(pp_valid, bool)
    push, pixel = hrl.act_push(variables, k_dlan, x, epsilon_push, ~do_pp & ~push_random,
                               chunk, train_config)
    return _combine(do_pp, want_pp, pp, push, pixel, stride, rgb, height)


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
    batch = sharding.constrain_worlds(to_batch(sample.items, sample.weights))  # over the devices
    train_state, m, priorities = hrl.update_step(train_state, batch, epoch, train_config)
    replay_state = buffer.update_priorities(replay_state, sample.indices, priorities)
    return train_state, replay_state, {k: m[k] for k in _UPDATE_METRICS}


def store_and_update(runtime: "_Runtime", n_updates: int, train_state: HRLTrainState,
                     replay_state, key: Array, items: dict, failed: Array, epoch: Array,
                     beta: Array):
    """``store``, then ``n_updates`` ``sampled_update`` calls (keys ``fold_in(key, i)``) if
    ``can_update``; the loop passes ``hrl_config.updates_at`` of its env step. Returns
    (train_state, replay_state, metric sums, updates done).

    The loop and the check run in Python around two jitted programs, not as a ``fori_loop``
    under ``lax.cond`` inside one: XLA:CPU ran the update 16x slower inside the loop (61 s vs
    3.8 s, DLAN width 16 at 80 x 40, batch 4; docs/design-notes.md "cpu preset")."""
    replay_state = runtime.store(replay_state, items, failed)
    sums = {k: jnp.zeros((), jnp.float32) for k in _UPDATE_METRICS}
    if n_updates == 0 or not bool(runtime.can_update(replay_state)):
        return train_state, replay_state, sums, 0
    for i in range(n_updates):
        train_state, replay_state, m = runtime.update(train_state, replay_state,
                                                      jax.random.fold_in(key, i), epoch, beta)
        sums = {k: sums[k] + m[k] for k in _UPDATE_METRICS}
    return train_state, replay_state, sums, n_updates


_UPDATE_METRICS = ("train/loss", "train/loss_push", "train/loss_high", "train/grad_norm",
                   "train/push_fraction", "train/bootstrap_push_fraction",
                   "train/tsus_gate_mean", "train/abs_td_push",
                   "train/abs_td_high", "train/q_high_mean", "train/q_push_max")


def _strip(state: EnvState) -> EnvState:
    """The state without ``info`` (reset and step give different info keys; stripping keeps one
    pytree structure, so every jitted function compiles once)."""
    return state.replace(info={})


# -- the runtime: env + compiled pieces ----------------------------------------------------------

class _Runtime:
    """The env and the jitted pieces of a run (built once per ``run_hclm``)."""

    def __init__(self, task_name: str, config: HCLMConfig, pick_place_policy):
        self.config = config
        self.option_arg = pick_place_policy  # what the caller passed (cache check)
        hc = config.hrl
        env_cfg = EnvConfig(push_reward_weight=hc.push_reward_weight,
                            pick_place_reward_weight=hc.pick_place_reward_weight,
                            task_failure_reward=hc.task_failure_reward)
        task = tasks.make(task_name) if isinstance(task_name, str) else task_name
        self.env = Env(task, env_cfg)
        push_length = env_cfg.primitive.push_length
        if config.train.dlan.push_length != push_length:
            raise ValueError(f"DLANConfig.push_length ({config.train.dlan.push_length} m) must equal "
                             f"the env's push length ({push_length} m): the push mask assumes it")
        self.batched = BatchedEnv(self.env)
        if isinstance(pick_place_policy, str):
            if pick_place_policy != ORACLE:
                raise ValueError(f"pick_place_policy must be a callable or {ORACLE!r}, got "
                                 f"{pick_place_policy!r}")
            pick_place_policy = rollout.oracle_policy(self.env)
        self.pick_place_policy = pick_place_policy
        self.valued_option = valued_option(pick_place_policy)
        self.buffer = make_buffer(config)
        train = static_train_config(config)
        self.policy = jax.jit(functools.partial(policy_step, train, config.obs_stride,
                                                pick_place_policy, self.valued_option))
        self.store = jax.jit(functools.partial(store, self.buffer), donate_argnums=(0,))
        self.can_update = jax.jit(functools.partial(can_update, self.buffer))
        self.update = jax.jit(functools.partial(sampled_update, train, self.buffer),
                              donate_argnums=(0, 1))
        self.store_and_update = functools.partial(store_and_update, self)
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
    """``config.train`` with the budget fields and the update rate (unused by ``act`` and
    ``update_step``) fixed, so that runs differing only in them share compiled programs."""
    hc = dataclasses.replace(config.hrl, epochs=1, validation_episodes=1, test_episodes=1,
                             updates_per_step=1)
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
    seeds = seeds_lib.train_seeds(n, first)
    reset_keys, _ = rollout.episode_keys(seeds)
    return reset_keys, seeds


class FreshWorlds:
    """Reset states of the next train episodes, drawn ``n`` at a time (issue 12 item 5).

    The loop used to reset the whole batch whenever any world ended and keep only the done
    worlds' new states: one batched reset (its clutter settles, about one primitive of
    simulation) per env step that ends an episode, which at 64 worlds is nearly every step. Here
    one batched reset draws the next ``n`` episodes at once and ``fill`` hands them out in episode
    order, so the simulator resets about ``n`` worlds per ``n`` episodes. Episode ``e`` always
    starts from the reset of train seed ``e``, whichever block drew it (one world's reset does not
    depend on the others in its batch: tests/test_batch_invariance.py), so the episodes and a
    run's results are those of the full-batch reset; a resumed run draws its first block from its
    next episode.
    """

    def __init__(self, reset: Callable[[Array], EnvState], n: int,
                 select: Callable[[Array, EnvState, EnvState], EnvState] = rollout.select_worlds):
        """``reset``: keys [n, 2] -> states [n]; ``select``: the runtime's jitted
        ``rollout.select_worlds`` (mask [n], where-true states, where-false states -> states)."""
        self._reset, self._select, self.n = reset, select, n
        self._block = None  # states of episodes self._first .. self._first + n - 1
        self._first = 0
        self.worlds_reset = 0  # worlds the simulator has reset (statistics)
        self._gather = jax.jit(lambda block, idx: jax.tree.map(lambda x: x[idx], block))

    def _covering(self, episode: int):
        if self._block is None or not self._first <= episode < self._first + self.n:
            keys, _ = _episode_keys(episode, self.n)
            self._block, self._first = self._reset(keys), episode
            self.worlds_reset += self.n
        return self._block

    def fill(self, done: np.ndarray, state: EnvState | None, first_episode: int) -> EnvState:
        """``state`` [n] with its ``done`` worlds (world order) starting episodes
        ``first_episode``, ``first_episode + 1``, ...; ``state`` None with all worlds done: the
        fresh batch of episodes ``first_episode .. + n - 1``."""
        done = np.asarray(done, bool)
        if state is None:
            if not done.all():
                raise ValueError("FreshWorlds.fill: with no state every world must be done")
            self._block = None  # a fresh batch is exactly one block, drawn at first_episode
        worlds = np.nonzero(done)[0]
        episodes = first_episode + np.arange(len(worlds))
        while len(worlds):
            block = self._covering(int(episodes[0]))
            here = episodes < self._first + self.n  # the rest comes from the next block
            idx = np.zeros(self.n, np.int32)
            idx[worlds[here]] = episodes[here] - self._first
            # placed as the worlds are (they may span several processes: hclm_jax.sharding)
            taken = self._gather(block, sharding.replicate(idx))
            mask = np.zeros(self.n, bool)
            mask[worlds[here]] = True
            state = taken if state is None and mask.all() else self._select(
                sharding.shard_worlds(mask), taken, state)
            worlds, episodes = worlds[~here], episodes[~here]
        return state


def check_option_checkpoint(checkpoint, task_name: str, option_network: str) -> dict:
    """The checkpoint config of the BC run ``checkpoint`` (run, checkpoint or step directory)
    if it can be ``task_name``'s frozen option of kind ``option_network``
    (``HCLMConfig.option_network``): trained on the clean task, by a method of that kind.
    Raises ``ValueError`` with one line saying what is wrong and how to train a fitting run."""
    clean = clean_task_name(task_name)
    method = "romannet-bc" if option_network == "grconvnet" else "two-stream"
    train = f"train one with `python -m experiments.train --task {clean} --method {method}`"
    try:
        saved = checkpoints.load_config(checkpoint)
    except checkpoints.CheckpointError as e:
        raise ValueError(f"option checkpoint {checkpoint}: {e}; {train}") from None
    kinds = {"grconvnet": ("romannet-bc",), "transporter": ("transporter", "two-stream")}
    if saved.get("method") not in kinds[option_network]:
        raise ValueError(
            f"option checkpoint {checkpoint} is a {saved.get('method')!r} run; an option of kind "
            f"{option_network!r} must be a {' or '.join(map(repr, kinds[option_network]))} BC run "
            f"of {clean!r}; {train}")
    if saved.get("task") != clean:
        raise ValueError(f"option checkpoint {checkpoint} was trained on {saved.get('task')!r}; "
                         f"{task_name!r} needs one of {clean!r}; {train}")
    return saved


def _resolve_pick_place(task_name: str, config: HCLMConfig, pick_place_policy):
    """(policy or "oracle", description) of the frozen pick&place option."""
    if pick_place_policy is not None:
        if isinstance(pick_place_policy, str):
            return pick_place_policy, "oracle (task's scripted oracle: the oracle-options ablation)"
        name = getattr(pick_place_policy, "__qualname__", None) or type(pick_place_policy).__name__
        return pick_place_policy, f"given callable {name}"
    clean = clean_task_name(task_name)
    if config.pick_place_checkpoint is None:
        method = "romannet-bc" if config.option_network == "grconvnet" else "two-stream"
        raise ValueError(
            f"HCLM needs a frozen pick&place option for {task_name!r}: pass pick_place_policy, or "
            f"set HCLMConfig.pick_place_checkpoint to a BC run of the clean task; train one with "
            f"`python -m experiments.train --task {clean} --method {method}`")
    check_option_checkpoint(config.pick_place_checkpoint, task_name, config.option_network)
    if config.option_network == "grconvnet":
        from hclm_jax.training import romannet_bc_train  # the GR-ConvNet option's loader

        agent, bc_cfg, step = romannet_bc_train.load_agent(config.pick_place_checkpoint, "best")
    else:
        agent, bc_cfg, step = bc_policy.load_agent(config.pick_place_checkpoint, "best")
    return agent.policy, f"bc {bc_cfg.method} {config.pick_place_checkpoint} (step {step})"
