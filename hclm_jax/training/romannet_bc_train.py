"""RoManNet-demo's pick and place GR-ConvNets trained by BC on the clean task's demos
(``python -m experiments.train --task block-insertion --method romannet-bc``; paper V-B, issue 13
item 2).

"RoManNet-demo uses BC to train the pick and place network on the same dataset as the
two-stream Transporter": the same demo datasets (``bc_train.load_or_collect_demos``, the same
``n_demos``), the same Ravens augmentation and HCLM's BC loss (``bc_update.preprocess``,
``romannet_bc.loss_fn``: softmax cross-entropy of the one-hot label on each map), Adam, the
env's 36 place bins, and the same loop, validation, checkpoints, test and ``results.json`` as
the Transporter runs (``bc_train.make_train`` / ``run_experiment`` with ``learner(config)``).
The nets are RoManNet's (``romannet_bc``: independent pick and place GR-ConvNets over rotated,
padded RGB-D views); the trained option is ``romannet_option.GRConvNetAgent``.
``load_bc_agent`` loads the option of a BC run of any method (``experiments.evaluate`` and
``render``).

Labels: a demo's heightmap pixels map to the nearest pixel of the nets' view
(``romannet_option.view_pixel``; the view is the heightmap subsampled by ``obs_stride``), its
place bin of 36 to the nearest of ``place_rotations`` (the identity at 36).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import Any, Mapping

import jax
import jax.numpy as jnp

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.algorithms import romannet as rm
from hclm_jax.algorithms import romannet_bc
from hclm_jax.networks.grconvnet import GRConvNetConfig
from hclm_jax.networks.transporter import TransporterConfig
from hclm_jax.training import bc_config, bc_train, checkpoints, romannet_option
from hclm_jax.training.bc_update import preprocess, sample_batch
from hclm_jax.training.presets import PRESETS

METHOD = "romannet-bc"
BC_METHODS = bc_config.METHODS + (METHOD,)  # every method whose run is a BC pick&place option
# ``cpu`` preset: the view of RoManNet's ``cpu`` preset (romannet_train: stride 4, width 8) and
# the two-stream BC run's schedule (bc_config: 10 demos, Adam 1e-3, batch 1, 1500 updates).
CPU_OBS_STRIDE = 4
CPU_WIDTH = 8


@dataclasses.dataclass(frozen=True)
class RoManNetBCConfig:
    """Settings of a ``romannet-bc`` run. The data and schedule fields mean what they mean in
    ``bc_config.TrainConfig`` (documented there): ``task``, ``n_demos``, ``steps``,
    ``batch_size``, ``log_every``, ``eval_every``, ``eval_episodes``, ``test_episodes``,
    ``rollout_batch_size``, ``seed``, ``time_budget_s``, ``preset``, ``compare_untrained``.

    Attributes:
      method: always ``"romannet-bc"`` (the label of results.json and the report).
      network: each of the two GR-ConvNets (``in_channels`` 4, RGB-D). RoManNet: width 32.
      place_rotations: place bins, a divisor of the env's 36. Paper (as the two-stream
        Transporter): 36.
      obs_stride: the nets see every ``obs_stride``-th heightmap pixel (a divisor of 320 and
        160). Ours: 1 in ``default``, 4 in ``cpu`` and ``small``.
      bc: Adam learning rate and augmentation (``bc.BCConfig``; HCLM's BC: 1e-4, augmented).
    """

    task: str = "block-insertion"
    method: str = METHOD
    network: GRConvNetConfig = dataclasses.field(default_factory=GRConvNetConfig)
    place_rotations: int = workspace.PLACE_ROTATIONS
    obs_stride: int = 1
    bc: bc.BCConfig = dataclasses.field(default_factory=bc.BCConfig)
    n_demos: int = 100
    steps: int = 6000
    batch_size: int = 8
    log_every: int = 100
    eval_every: int = 1000
    eval_episodes: int = 100
    test_episodes: int = 100
    rollout_batch_size: int = 50
    seed: int = 0
    time_budget_s: float = 0.0
    preset: str = "custom"
    compare_untrained: bool = False

    def __post_init__(self):
        check.instance_of(self, "preset", str)
        check.boolean(self, "compare_untrained")
        check.one_of(self, "method", (METHOD,))
        check.instance_of(self, "network", GRConvNetConfig)
        check.positive_int(self, "obs_stride")
        h, w = workspace.IMAGE_SHAPE
        check.require(self, "obs_stride", h % self.obs_stride == 0 and w % self.obs_stride == 0,
                      f"a divisor of the {h}x{w} heightmap's sides")
        bc_config.check_schedule(self)
        self.algo  # RoManNetConfig's checks of network and place_rotations

    @property
    def seeds(self) -> tuple[int, ...]:
        """Always (): one seed per run (``bc_train`` reads ``TrainConfig.seeds``; several seeds
        in one run are built for the Transporter nets only)."""
        return ()

    @property
    def run_seeds(self) -> tuple[int, ...]:
        """The seeds this run trains: ``(seed,)`` (as ``TrainConfig.run_seeds``)."""
        return (self.seed,)

    @property
    def algo(self) -> rm.RoManNetConfig:
        """The nets' ``RoManNetConfig`` (GR-ConvNet, view shape, place bins; RL fields unused)."""
        h, w = workspace.IMAGE_SHAPE
        return rm.RoManNetConfig(network=self.network, place_rotations=self.place_rotations,
                                 image_shape=(h // self.obs_stride, w // self.obs_stride))

    def checkpoint_config(self) -> dict:
        """What a checkpoint must agree with (``TrainConfig.checkpoint_config``'s fields and the
        view's stride and place bins)."""
        keep = ("task", "method", "network", "place_rotations", "obs_stride", "bc", "n_demos",
                "batch_size", "seed", "preset")
        return {k: checkpoints.to_jsonable(getattr(self, k)) for k in keep}


def preset_config(preset: str = "default", task: str = "block-insertion",
                  **overrides) -> RoManNetBCConfig:
    """``RoManNetBCConfig`` of a preset, with field overrides (None values are ignored).

    - ``default`` (one GPU): RoManNet's width 32 at full resolution; the BC ``default``
      schedule (100 demos, 6000 updates at batch 8, validation of 100 every 1000, test of 100).
    - ``cpu`` (2-core CPU): the view of RoManNet's ``cpu`` preset (``CPU_OBS_STRIDE`` 4: 80 x 40,
      width ``CPU_WIDTH`` 8) and the two-stream ``cpu`` run's schedule (10 demos, Adam
      ``bc_config.CPU_LEARNING_RATE``, batch 1, 1500 updates, validation of 20 every 500, test
      of 100, one episode at a time, the untrained nets on the same test episodes).
    - ``small`` (smoke run): width 2, one residual block, stride 4; the BC ``small`` schedule
      (2 demos, 20 updates at batch 2, validation of 2 every 10, test of 2).
    Every preset keeps the env's 36 place bins.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    overrides = {"preset": preset, **{k: v for k, v in overrides.items() if v is not None}}
    if preset == "cpu":
        base = RoManNetBCConfig(task=task, network=GRConvNetConfig(width=CPU_WIDTH),
                                obs_stride=CPU_OBS_STRIDE, n_demos=10,
                                bc=bc.BCConfig(learning_rate=bc_train.CPU_LEARNING_RATE),
                                steps=1500, batch_size=1, log_every=100, eval_every=500,
                                eval_episodes=20, test_episodes=100, rollout_batch_size=1,
                                compare_untrained=True)
    elif preset == "small":
        base = RoManNetBCConfig(task=task, network=GRConvNetConfig(width=2, n_residual=1),
                                obs_stride=4, n_demos=2, steps=20, batch_size=2, log_every=10,
                                eval_every=10, eval_episodes=2, test_episodes=2,
                                rollout_batch_size=2)
    else:
        base = RoManNetBCConfig(task=task)
    if "log_every" not in overrides and ("steps" in overrides or "eval_every" in overrides):
        # As bc_config.preset_config: chunks divide both the step budget and the validation period.
        steps = overrides.get("steps", base.steps)
        eval_every = min(overrides.get("eval_every", base.eval_every), steps)
        log_every = math.gcd(math.gcd(base.log_every, steps), eval_every)
        overrides.update(log_every=log_every,
                         eval_every=max(eval_every - eval_every % log_every, log_every))
    return dataclasses.replace(base, **overrides)


def config_from_checkpoint(directory) -> RoManNetBCConfig:
    """A ``RoManNetBCConfig`` rebuilt from a checkpoint directory's ``config.json``."""
    return checkpoints.from_jsonable(RoManNetBCConfig, checkpoints.load_config(directory))


def is_romannet_bc_checkpoint(directory) -> bool:
    """Whether ``directory`` (run, checkpoint or step directory) holds a ``romannet-bc`` run.
    Raises ``checkpoints.CheckpointError`` if it holds no checkpoint config."""
    return checkpoints.load_config(directory).get("method") == METHOD


# -- the update --------------------------------------------------------------------------------

def to_batch(config: RoManNetBCConfig, x6: jax.Array, p0: jax.Array, p1: jax.Array,
             rot: jax.Array) -> romannet_bc.Batch:
    """``bc_update.preprocess``' output (x [B, H, W, 6], heightmap pixels [B, 2], env bins [B])
    -> the nets' ``romannet_bc.Batch`` (RGB-D view, view pixels, bins of ``place_rotations``)."""
    shape = config.algo.image_shape
    s = config.obs_stride
    return romannet_bc.Batch(obs=romannet_option.view(x6, s),
                             pick=romannet_option.view_pixel(p0, s, shape),
                             place=romannet_option.view_pixel(p1, s, shape),
                             place_bin=romannet_option.place_bin(rot, config.place_rotations))


def sampled_update(config: RoManNetBCConfig, state: romannet_bc.BCState,
                   data: Mapping[str, jax.Array], key: jax.Array):
    """One update on ``batch_size`` transitions drawn with ``key`` (with replacement), augmented
    as the Transporter's (``preprocess``). Returns (state, metrics of ``romannet_bc.update_step``
    and ``augment_applied``)."""
    k_batch, k_aug = jax.random.split(key)
    x6, p0, p1, rot, applied = preprocess(config.bc, sample_batch(data, k_batch, config.batch_size),
                                          k_aug)
    state, m = romannet_bc.update_step(state, to_batch(config, x6, p0, p1, rot), config.algo,
                                       config.bc.learning_rate)
    return state, {**m, "augment_applied": jnp.mean(applied)}


def make_chunk_fn(config: RoManNetBCConfig):
    """``(state, data, key) -> (state, mean metrics)`` of ``log_every`` jitted updates (a Python
    loop, keys ``split(key, log_every)``, as ``bc_update.make_chunk_fn`` without ``scan_chunks``);
    the input state's buffers are donated."""
    one = jax.jit(functools.partial(sampled_update, config), donate_argnums=(0,))

    def chunk(state, data, key):
        ms = []
        for k in jax.random.split(key, config.log_every):
            state, m = one(state, data, k)
            ms.append(m)
        return state, jax.tree_util.tree_map(lambda *v: jnp.mean(jnp.stack(v)), *ms)

    return chunk


def init_state(config: RoManNetBCConfig, key: jax.Array) -> romannet_bc.BCState:
    """Fresh nets (``romannet_bc.init_variables``) and Adam state, step 0."""
    params = romannet_bc.init_variables(config.algo, key)
    return romannet_bc.init_state(params, config.bc.learning_rate)


def agent(config: RoManNetBCConfig, state: romannet_bc.BCState) -> romannet_option.GRConvNetAgent:
    return romannet_option.GRConvNetAgent(config.algo, config.obs_stride, state.params)


def load_agent(checkpoint: str | os.PathLike, step: int | str = "best"
               ) -> tuple[romannet_option.GRConvNetAgent, RoManNetBCConfig, int]:
    """(agent, config, step) of a ``romannet-bc`` checkpoint, run or step directory (a step
    directory selects that step). Raises ``checkpoints.CheckpointError``, also for a checkpoint
    of another method."""
    root = checkpoints.checkpoint_root(checkpoint)
    if not is_romannet_bc_checkpoint(root):
        raise checkpoints.CheckpointError(
            f"{checkpoint} is a {checkpoints.load_config(root).get('method')!r} run, not a "
            f"{METHOD!r} run (python -m experiments.train --method {METHOD})")
    name = os.path.basename(os.path.normpath(checkpoint))
    if name.startswith(checkpoints.STEP_PREFIX):
        try:
            step = int(name[len(checkpoints.STEP_PREFIX):])
        except ValueError:
            raise checkpoints.CheckpointError(f"bad step directory name {checkpoint}") from None
    config = config_from_checkpoint(root)
    ckpt = checkpoints.CheckpointManager(root, None, metric=bc_train.BEST_METRIC)
    target = jax.eval_shape(functools.partial(init_state, config), jax.random.key(0))
    state, meta = ckpt.restore(target, step)
    return agent(config, state), config, int(meta["step"])


def load_bc_agent(checkpoint: str | os.PathLike, step: int | str = "best"):
    """(agent, config, step) of the greedy pick&place option of a BC run of any method
    (``BC_METHODS``): a ``romannet-bc`` run as ``load_agent`` (``GRConvNetAgent``,
    ``RoManNetBCConfig``), a Transporter / two-stream run as ``bc_train.load_agent``
    (``TransporterAgent``, ``TrainConfig``). Both agents have ``rollout_policy``
    (``policy(variables, key, state)``), ``variables`` and ``policy(key, state)``; both configs
    ``method``, ``task`` and ``preset``. What ``experiments.evaluate`` and ``render`` load.

    Raises:
      checkpoints.CheckpointError: no checkpoint, or a corrupt one.
      ValueError: a checkpoint of a run that is not a BC option (e.g. ``--method romannet``).
    """
    saved = checkpoints.load_config(checkpoint)
    method = saved.get("method") if isinstance(saved, dict) else None
    if method == METHOD:
        return load_agent(checkpoint, step)
    if method is None and isinstance(saved, dict) and {"algo", "num_envs"} <= set(saved):
        from hclm_jax.training import romannet_train  # its checkpoint config has no method

        method = romannet_train.METHOD
    if method is not None and method not in bc_config.METHODS:
        raise ValueError(f"{checkpoint} is a {method!r} run, not a pick&place option trained by "
                         f"BC (a run of --method {', '.join(BC_METHODS)})")
    return bc_train.load_agent(checkpoint, step)


def load_bc_agents(checkpoint: str | os.PathLike, step: int | str = "best"):
    """``([(seed, agent, step)], config)``: every seed of a BC run of any method, as
    ``load_bc_agent`` loads one; a several-seed run (``--seeds``) gives each seed, with "best"
    each from its own best step (``bc_train.load_seed_agents``); other runs give one entry."""
    saved = checkpoints.load_config(checkpoint)
    if isinstance(saved, dict) and saved.get("seeds") and saved.get("method") in bc_config.METHODS:
        config = bc_train.config_from_checkpoint(checkpoints.checkpoint_root(checkpoint))
        return bc_train.load_seed_agents(checkpoint, step, config), config
    agent, config, st = load_bc_agent(checkpoint, step)
    return [(config.seed, agent, st)], config


def _check(data: Mapping[str, Any]) -> None:
    # The demos as recorded (what the Transporter trains on): full-resolution heightmaps, the
    # env's 36 place bins; ``to_batch`` maps them onto the view.
    bc_train.check_transitions(data, TransporterConfig())


def learner(config: RoManNetBCConfig) -> bc_train.Learner:
    """The ``bc_train.Learner`` of RoManNet-demo's two GR-ConvNets."""

    def load(checkpoint, step):
        a, _, step = load_agent(checkpoint, step)
        return a, step

    return bc_train.Learner(
        check=_check, init=functools.partial(init_state, config),
        abstract=lambda: jax.eval_shape(functools.partial(init_state, config), jax.random.key(0)),
        chunk=make_chunk_fn(config), agent=functools.partial(agent, config), load=load)


def run_experiment(config: RoManNetBCConfig, run_dir: str | os.PathLike,
                   dataset_path: str | os.PathLike, resume: bool = False, progress: bool = True,
                   **kwargs) -> dict:
    """Demos (collected if missing) -> BC of the GR-ConvNets -> test of the best checkpoint ->
    ``results.json`` (``bc_train.run_experiment`` with ``learner(config)``; ``kwargs`` go
    there)."""
    return bc_train.run_experiment(config, run_dir, dataset_path, resume=resume,
                                   progress=progress, learner=learner(config), **kwargs)
