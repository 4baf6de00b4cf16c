"""The BC pick&place option as a policy (used by BC validation, HRL and the baselines):
``greedy_actions`` (argmax pick, then argmax place x rotation given that pick, with the option's
confidence), ``TransporterAgent``, ``params_policy`` (weights as an argument: one compile per
network config) and ``load_agent`` (an agent from a checkpoint). ``bc_train`` re-exports every
name.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.env.env import PICK_PLACE, Action
from hclm_jax.networks.transporter import PickNet, PlaceNet, TransporterConfig
from hclm_jax.training import checkpoints

from hclm_jax.training.bc_config import (BEST_METRIC, TrainConfig, config_from_checkpoint,
                                         seed_metric)
from hclm_jax.training.bc_update import (TrainState, _variables, abstract_train_state,
                                         make_networks, seed_slice)


# -- the policy ---------------------------------------------------------------------------------

def greedy_actions(pick: PickNet, place: PlaceNet, pick_variables, place_variables,
                   rgb: jax.Array, height: jax.Array):
    """Greedy pick&place of a batch of observations, with the option's confidence.

    Args:
      rgb: uint8 [B, H, W, 3]; height: float [B, H, W] metres.
    Returns:
      (p0 [B, 2] int32, p1 [B, 2] int32, rot [B] int32 of ``place_rotations``, confidence [B]
      float32): confidence is the largest softmax probability of the pick attention over all
      pixels (in (0, 1]), the option's value in the implicit-greedy selection of the "HCLM w/o
      hierarchical policy" ablation (``HRLConfig.high_level``). Ours: the paper does not say
      which BC output it compared with the push Q values. Callers that drop it pay nothing
      (XLA removes the unused softmax).
    """
    x = workspace.network_input(rgb, height)
    pick_logits = pick.apply(pick_variables, x)
    p0, _ = jax.vmap(bc.argmax_action)(pick_logits)
    p1, rot = jax.vmap(bc.argmax_action)(place.apply(place_variables, x, p0))
    flat = pick_logits.reshape(pick_logits.shape[0], -1).astype(jnp.float32)
    confidence = jnp.max(jax.nn.softmax(flat, axis=-1), axis=-1)
    return p0, p1, rot, confidence


class TransporterAgent:
    """Greedy BC policy of a pick and a place net (Transporter or two-stream).

    ``act(rgb, height)`` takes one observation ([H, W, 3], [H, W]) or a batch ([B, ...]) and
    returns an ``env.Action`` (pick&place) of the same batch shape; ``policy(key, state)`` reads
    ``state.obs`` of an ``EnvState`` (batched or not) and returns (Action, valid = all True): the
    rollout policy signature.
    """

    def __init__(self, config: TransporterConfig, pick_variables, place_variables):
        self.config = config
        self.pick_variables, self.place_variables = pick_variables, place_variables
        self._act = jax.jit(functools.partial(greedy_actions, PickNet(config), PlaceNet(config)))

    @classmethod
    def from_state(cls, config: TransporterConfig, state: TrainState) -> "TransporterAgent":
        return cls(config, _variables(state.pick), _variables(state.place))

    def act(self, rgb, height):
        return self._act_and_value(rgb, height)[0]

    def _act_and_value(self, rgb, height):
        """(``env.Action``, confidence [] or [B] float32) of one observation or a batch."""
        single = jnp.ndim(rgb) == 3
        rgb, height = (rgb[None], height[None]) if single else (rgb, height)
        p0, p1, rot, confidence = self._act(self.pick_variables, self.place_variables, rgb, height)
        prim = jnp.full(rot.shape, PICK_PLACE, jnp.int32)
        action = Action(primitive=prim, p0=p0, p1=p1, rot=rot)
        if single:
            action, confidence = jax.tree_util.tree_map(lambda a: a[0], (action, confidence))
        return action, confidence

    def policy(self, key, state):
        del key  # greedy
        action = self.act(state.obs.rgb, state.obs.height)
        return action, jnp.ones(jnp.shape(action.rot), bool)

    __call__ = policy

    def valued_policy(self, key, state):
        """``policy`` with the option's value: (Action, valid, confidence [] or [B] float32),
        the confidence of ``greedy_actions`` from the same network pass."""
        del key  # greedy
        action, confidence = self._act_and_value(state.obs.rgb, state.obs.height)
        return action, jnp.ones(jnp.shape(action.rot), bool), confidence

    @property
    def variables(self) -> tuple:
        """(pick variables, place variables): the ``params`` of ``params_policy(config)``."""
        return self.pick_variables, self.place_variables

    @property
    def rollout_policy(self) -> Callable:
        """``policy(variables, key, state)``: ``params_policy(config)``, run with ``variables``
        (``bc_train.make_env_evaluator``)."""
        return params_policy(self.config)


@functools.lru_cache(maxsize=8)
def params_policy(config: TransporterConfig) -> Callable:
    """``policy(variables, key, state) -> (Action, valid)`` for one world, with the weights an
    argument (``rollout.run_episodes(..., params=agent.variables)``): one compiled program per
    network config, reused by every validation of a run instead of one compile per checkpoint."""
    pick, place = PickNet(config), PlaceNet(config)

    def policy(variables, key, state):
        del key  # greedy
        p0, p1, rot, _ = greedy_actions(pick, place, variables[0], variables[1],
                                        state.obs.rgb[None], state.obs.height[None])
        action = Action(primitive=jnp.int32(PICK_PLACE), p0=p0[0], p1=p1[0], rot=rot[0])
        return action, jnp.ones((), bool)

    return policy


# -- restoring a policy -------------------------------------------------------------------------

def load_agent(checkpoint: str | os.PathLike, step: int | str = "best", seed: int | None = None
               ) -> tuple[TransporterAgent, TrainConfig, int]:
    """(agent, config, step) from a checkpoint directory, run directory or step directory
    (a step directory selects that step). A several-seed run (``TrainConfig.seeds``) needs
    ``seed``: one of its seeds, whose own best step "best" then means (``load_seed_agents``
    loads them all). Raises ``checkpoints.CheckpointError``."""
    path, root, step = _checkpoint_step(checkpoint, step)
    config = config_from_checkpoint(root)
    if config.seeds:
        if seed is None:
            raise checkpoints.CheckpointError(
                f"{root} holds a several-seed run (seeds {', '.join(map(str, config.seeds))}); "
                "one seed's option is needed here: use a run of one seed (experiments.train "
                "--seed S) as the option; python -m experiments.evaluate tests every seed of "
                "this run")
        by_seed = {s: (a, st) for s, a, st in load_seed_agents(path, step, config)}
        if seed not in by_seed:
            raise checkpoints.CheckpointError(
                f"{root} holds seeds {', '.join(map(str, config.seeds))}, not seed {seed}")
        agent, step = by_seed[seed]
        return agent, config, step
    if seed is not None and seed != config.seed:
        raise checkpoints.CheckpointError(f"{root} holds seed {config.seed} only, not seed {seed}")
    ckpt = checkpoints.CheckpointManager(root, None, metric=BEST_METRIC)
    nets = make_networks(config.network, config.bc.learning_rate,
                         config.bc.flat_optimizer)
    state, meta = ckpt.restore(abstract_train_state(nets), step)
    return TransporterAgent.from_state(config.network, state), config, int(meta["step"])


def load_seed_agents(checkpoint: str | os.PathLike, step: int | str = "best",
                     config: TrainConfig | None = None
                     ) -> list[tuple[int, TransporterAgent, int]]:
    """``[(seed, agent, step)]`` of every seed of a checkpoint, in the run's seed order. With
    ``step`` "best" each seed comes from its own best step (its validation success,
    ``seed_metric``; the earliest on ties; the latest step if none was validated), as a run of
    that seed alone would be tested; any other ``step`` loads that step for every seed. A
    one-seed run gives one entry."""
    path, root, step = _checkpoint_step(checkpoint, step)
    config = config_from_checkpoint(root) if config is None else config
    if not config.seeds:
        agent, _, st = load_agent(path, step)
        return [(config.seed, agent, st)]
    nets = make_networks(config.network, config.bc.learning_rate,
                         config.bc.flat_optimizer)
    n = len(config.seeds)
    abstract = abstract_train_state(nets, n)
    ckpt = checkpoints.CheckpointManager(root, None, metric=BEST_METRIC)
    steps = [ckpt.resolve(ckpt.best_step(seed_metric(s)) if step == "best" else step)
             for s in config.seeds]
    restored = {st: ckpt.restore(abstract, st)[0] for st in sorted(set(steps))}
    return [(s, TransporterAgent.from_state(config.network, seed_slice(restored[st], i)), st)
            for i, (s, st) in enumerate(zip(config.seeds, steps))]


def _checkpoint_step(checkpoint, step):
    """(path, checkpoint root, step): a ``step_*`` directory selects its own step."""
    path = Path(checkpoint)
    root = checkpoints.checkpoint_root(path)
    if path.name.startswith(checkpoints.STEP_PREFIX):
        try:
            step = int(path.name[len(checkpoints.STEP_PREFIX):])
        except ValueError:
            raise checkpoints.CheckpointError(f"bad step directory name {path}") from None
    return path, root, step
