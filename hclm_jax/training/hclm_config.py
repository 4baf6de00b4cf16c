"""Settings of an HCLM run (``HCLMConfig``), its presets (``preset_config``) and the HRL
methods and ablations built on them (``as_method``, ``ABLATIONS``; paper V-B, Table IV).
``hrl_train`` re-exports every name.
"""
from __future__ import annotations

import dataclasses

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.algorithms.hrl import HRLTrainConfig
from hclm_jax.algorithms.hrl_config import (TPG_CONFIG, ExplorationConfig, HRLConfig, ReplayConfig,
                                            SEQConfig)
from hclm_jax.env import tasks
from hclm_jax.networks.dlan import DLANConfig
from hclm_jax.networks.two_stream import TwoStreamConfig
from hclm_jax.training import checkpoints, presets
from hclm_jax.training.presets import PRESETS


# ``cpu`` preset sizes (docs/design-notes.md "cpu preset"): DLAN's view stride, epochs, episodes.
CPU_OBS_STRIDE = 4
CPU_EPOCHS = 6
CPU_EPISODES_PER_EPOCH = 20
CPU_LEARNING_RATE = 1e-3  # DLAN's Adam step size at the ``cpu`` preset (preset_config)
CPU_UPDATES_PER_STEP = 2  # updates per world-step at the ``cpu`` preset (preset_config)
BEST_METRIC = "eval/success_rate"
RESULTS_FILE = "results.json"
ORACLE = "oracle"  # ``pick_place_policy="oracle"``: the task's scripted oracle as the option
# ``HCLMConfig.option_network``: the kind of BC run ``pick_place_checkpoint`` must be.
OPTION_NETWORKS = ("transporter", "grconvnet")
# ``default`` preset's ``updates_per_step`` on the long-horizon tasks, clean or cluttered (ours;
# the paper gives no update rate; docs/design-notes.md "Fewer updates on the long-horizon
# tasks"): their training episodes run up to 20 steps, 5-10 times the short tasks', so at
# HRLConfig's 1 update per world-step the protocol's updates alone project 35-51 minutes on one
# H100, above issue 12's 20 for the whole protocol. 0.11 is ``experiments.bench --what train
# --tasks cluttered``'s largest rate that fits 20 minutes at the step limit on all three
# (fit_updates_per_step_high: 0.11, 0.11, 0.12). Measured at this rate: cluttered-block-stacking
# with the oracle option, 84 of 100 test episodes against the oracle alone's 29, the protocol in
# 16.9 minutes with its compiles on one H100 (session 33, docs/results.md).
LONG_HORIZON_TASKS = ("stack-block-pyramid", "block-stacking", "packing-boxes")
LONG_HORIZON_UPDATES_PER_STEP = 0.11


# -- config ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class HCLMConfig:
    """Settings of an HCLM run (frozen, typed; bad values raise ``ValueError``).

    Algorithm constants (gamma, tau, epsilons, SEQ, replay size and batch, learning rate, epochs,
    episodes per epoch, validation/test episodes, updates per step, target period, STP weights)
    live in ``train.hrl`` (``hrl_config.HRLConfig``, documented there); the network in
    ``train.dlan``.

    Attributes:
      train: DLAN architecture + HRL constants (``hrl.HRLTrainConfig``).
      num_envs: worlds stepped at once in training, validation and test (one compiled batch).
        Ours: 100 in ``default`` (one GPU): as many as the 100 validation and test episodes, so
        each of those 21 phases runs in one wave as long as its longest episode, where 64 worlds
        ran two (docs/design-notes.md "100 worlds in the default preset"; 64 until session 32);
        2 in ``small``.
      obs_stride: DLAN sees every ``obs_stride``-th heightmap pixel (``dlan_view``); must divide
        320 and 160, and ``train.dlan.image_shape`` must be (320 / s, 160 / s). Ours: 1 in
        ``default`` (paper resolution), 4 in ``small``.
      pick_place_checkpoint: BC checkpoint (run, checkpoint or step directory of
        ``python -m experiments.train --task <clean task> --method two-stream``) of the frozen
        pick&place option, used when ``run_hclm`` gets no ``pick_place_policy``.
      option_network: what ``pick_place_checkpoint`` holds: "transporter" (default, HCLM's: a
        ``--method two-stream`` or ``transporter`` BC run, ``bc_policy.TransporterAgent``) or
        "grconvnet" (RoManNet-demo's, paper V-B: a ``--method romannet-bc`` run, RoManNet's pick
        and place GR-ConvNets, ``romannet_option.GRConvNetAgent``).
      seed: seed of DLAN's init, exploration and replay sampling (episode seeds come from
        ``seeds.train_seeds`` and do not depend on it).
      progress: tqdm bars on stderr.
      time_budget_s: wall-clock seconds of this session (compilation included) after which no
        further training epoch starts; the epoch in progress is validated and checkpointed, then
        the best checkpoint is tested as usual. 0 (default) = train all ``epochs``. Ours, for
        fixed-length GPU sessions; ``results.json`` says whether it cut the run short.
      preset: name of the preset the settings started from (``preset_config``; "custom"
        otherwise): a label for results.json and the report.
      compare_pick_place_only: after the test, also run the frozen pick&place option alone
        (the Pick&Place-only baseline, paper Table II) on the same test episodes; results.json
        gets ``pick_place_only_*`` and the summary sentence compares the two. Ours; on in the
        ``cpu`` preset.
      task_settings: ``task.*`` overrides (``hclm_jax.overrides``) of the task's default config
        for training, validation, test and ``evaluate_run``, e.g. ``("task.clutter.layout=pile",)``;
        ``experiments.train --set task.KEY=VALUE`` puts them here. Default (): the task as
        registered. Part of the checkpoint's identity (a resume must use the same).
      seeds: several seeds trained in one run (ours; issue 16 item 2; ``hrl_seeds``): each
        seed's DLAN, optimizer state, replay, worlds and exploration keys are its own, stacked
        along a leading seed axis and stepped and updated together; each seed's checkpoints,
        metrics and results are those of the one-seed run with ``seed`` S in ``RUN_DIR/seed_S``,
        and ``RUN_DIR/results.json`` gives the mean and standard deviation over seeds. () (the
        default): the one seed ``seed``; else two or more distinct non-negative ints.
    """

    train: HRLTrainConfig = dataclasses.field(default_factory=HRLTrainConfig)
    num_envs: int = 64
    obs_stride: int = 1
    pick_place_checkpoint: str | None = None
    option_network: str = "transporter"
    seed: int = 0
    progress: bool = True
    time_budget_s: float = 0.0
    preset: str = "custom"
    compare_pick_place_only: bool = False
    task_settings: tuple[str, ...] = ()
    seeds: tuple[int, ...] = ()

    def __post_init__(self):
        check.require(self, "seeds", isinstance(self.seeds, tuple) and (not self.seeds or (
            len(self.seeds) >= 2 and len(set(self.seeds)) == len(self.seeds)
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                    for x in self.seeds))),
            "a tuple of two or more distinct non-negative ints, or () for the one seed")
        check.require(self, "task_settings", all(
            isinstance(x, str) and x.startswith("task.") and "=" in x for x in self.task_settings),
            "task.KEY=VALUE strings")
        check.instance_of(self, "preset", str)
        check.boolean(self, "compare_pick_place_only")
        check.one_of(self, "option_network", OPTION_NETWORKS)
        check.instance_of(self, "train", HRLTrainConfig)
        for name in ("num_envs", "obs_stride"):
            check.positive_int(self, name)
        check.real(self, "time_budget_s", 0, unit="s", note="0: no budget")
        check.non_negative_int(self, "seed")
        h, w = workspace.IMAGE_SHAPE
        s = self.obs_stride
        check.require(self, "obs_stride", h % s == 0 and w % s == 0,
                      f"a divisor of the {h}x{w} heightmap's sides")
        check.require(self, "train.dlan.image_shape",
                      tuple(self.train.dlan.image_shape) == (h // s, w // s),
                      f"{(h // s, w // s)} for obs_stride={s}", tuple(self.train.dlan.image_shape))
        check.require(self, "train.dlan.n_rotations",
                      self.train.dlan.n_rotations == workspace.PUSH_ROTATIONS,
                      f"the env's {workspace.PUSH_ROTATIONS} push bins", self.train.dlan.n_rotations)
        check.require(self, "pick_place_checkpoint",
                      self.pick_place_checkpoint is None or isinstance(self.pick_place_checkpoint, str),
                      "a path string or None")

    @property
    def hrl(self) -> HRLConfig:
        return self.train.hrl

    @property
    def run_seeds(self) -> tuple[int, ...]:
        """The seeds this run trains: ``seeds``, or ``(seed,)``."""
        return self.seeds or (self.seed,)

    def checkpoint_config(self) -> dict:
        """What a checkpoint must agree with to be resumed: everything but the budget (epochs,
        validation/test episodes), the option's path, the progress bars and
        ``hrl.push_maps``, ``hrl.update_chunk`` and ``hrl.act_chunk`` (equal results either way). ``option_network``
        is recorded only when it is not the default "transporter", so that runs written before
        the field existed resume, and ``config_from_checkpoint`` rebuilds the option's kind."""
        d = checkpoints.to_jsonable(self)
        for k in ("epochs", "validation_episodes", "test_episodes"):
            d["train"]["hrl"].pop(k)
        for k in ("push_maps", "act_chunk", "update_chunk"):  # how it computes, not what
            d["train"]["hrl"].pop(k)
        d.pop("pick_place_checkpoint")
        if self.option_network == "transporter":
            d.pop("option_network")
        d.pop("progress")
        d.pop("time_budget_s")
        d.pop("preset")
        d.pop("compare_pick_place_only")
        d.pop("seeds")  # each seed's checkpoints are a one-seed run's (``hrl_seeds``)
        if not self.task_settings:
            d.pop("task_settings")  # runs written before the field existed resume
        return d


def preset_config(preset: str = "default", pick_place_checkpoint: str | None = None,
                  clip_weights: str | None = None, task: str | None = None,
                  **overrides) -> HCLMConfig:
    """``HCLMConfig`` of a preset for ``task`` (None: a short task's), with top-level field
    overrides (None values are ignored). Raises ValueError for an unknown preset or task.

    - ``default`` (one GPU): DLAN at full resolution with the published widths (CLIP RN50 if
      ``clip_weights`` is given, else the lighter RGB encoder), 100 envs, HRLConfig's defaults
      (20 epochs x 100 episodes, 100 validation and 100 test episodes, replay 10k, batch 8)
      but ``act_chunk=8`` (acting runs the option and the push maps only on the worlds that
      use them, 8 at a time) and ``push_maps="needed"`` with HRLConfig's ``update_chunk`` 4:
      on one H200 (session 27) that update ran 13.07 updates/s against 11.53 for ``"batch"``
      (every transition's maps), 10.57 with chunk 2 and 10.86 with chunk 8; ``"push-transitions"``,
      which runs the transitions in turn, ran 4.89 (session 22; docs/results.md). On the
      ``LONG_HORIZON_TASKS`` ``updates_per_step`` is ``LONG_HORIZON_UPDATES_PER_STEP`` (0.11):
      the protocol then fits one GPU lease (``preset_updates_per_step``).
    - ``small`` (2-core CPU smoke run, minutes): DLAN on the heightmap subsampled by 4 (80 x 40),
      widths 4 (high level 8), 2 envs, 2 epochs x 2 episodes, 2 validation and 2 test episodes,
      replay 64, batch 2, updates from 2 transitions on, tau 1, target period 10.
    - ``cpu`` (a real run on a 2-core CPU, under an hour with validation and a 100-episode
      test; sizes measured in docs/design-notes.md "cpu preset"): DLAN on the heightmap
      subsampled by ``CPU_OBS_STRIDE`` (80 x 40, 12.5 mm pixels) with widths 16 (high level 64),
      one world, ``CPU_EPOCHS`` epochs x ``CPU_EPISODES_PER_EPOCH`` episodes, 10 validation
      episodes per epoch, 100 test episodes, replay 2000, batch 4 from 8 transitions on, Adam
      lr ``CPU_LEARNING_RATE`` (1e-3) and 2 updates per env step (lr 1e-4 and 1 update per
      step validated at 0 % in every epoch: the high level never learned to pick; session 6's
      run with these values validated at 60 % after epoch 3), TSUS tau = 1 epoch (5 of the 6
      epochs in stage two), push epsilon annealed over 3 epochs, target period 50 updates; SEQ's
      pixel constants scaled to the coarser pixels (k_x 2, k_y 1, sigma 1 / 0.5: the same 2.5 cm
      by 1 cm region as the paper-scale 8 / 3 at 3.125 mm); ``act_chunk=1`` (the one world
      runs only the network it uses: the option, or the push maps of a greedy push).
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    use_clip = clip_weights is not None
    h, w = workspace.IMAGE_SHAPE
    overrides = {"preset": preset, **overrides}
    if preset == "cpu":
        stride, width = CPU_OBS_STRIDE, 16
        dl = DLANConfig(two_stream=TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights,
                                                   rgb_width=width, decoder_width=width,
                                                   depth_width=width),
                        image_shape=(h // stride, w // stride), high_width=4 * width,
                        high_hidden=4 * width)
        hc = HRLConfig(tau=1, learning_rate=CPU_LEARNING_RATE,
                       updates_per_step=preset_updates_per_step(preset, task),
                       epochs=CPU_EPOCHS, episodes_per_epoch=CPU_EPISODES_PER_EPOCH,
                       validation_episodes=10, test_episodes=100, target_update_period=50,
                       seq=SEQConfig(sigma_x=1.0, sigma_y=0.5, k_x=2, k_y=1),
                       exploration=ExplorationConfig(push_epsilon_decay_epochs=3.0),
                       replay=ReplayConfig(buffer_size=2000, batch_size=4, min_size=8),
                       act_chunk=1)
        base = HCLMConfig(train=HRLTrainConfig(dlan=dl, hrl=hc), num_envs=1, obs_stride=stride,
                          pick_place_checkpoint=pick_place_checkpoint, compare_pick_place_only=True)
    elif preset == "small":
        stride = 4
        dl = DLANConfig(two_stream=TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights,
                                                   rgb_width=4, decoder_width=4, depth_width=4),
                        image_shape=(h // stride, w // stride), high_width=8, high_hidden=8)
        hc = HRLConfig(tau=1, epochs=2, episodes_per_epoch=2, validation_episodes=2,
                       test_episodes=2, target_update_period=10,
                       updates_per_step=preset_updates_per_step(preset, task),
                       exploration=ExplorationConfig(push_epsilon_decay_epochs=2.0),
                       replay=ReplayConfig(buffer_size=64, batch_size=2, min_size=2))
        base = HCLMConfig(train=HRLTrainConfig(dlan=dl, hrl=hc), num_envs=2, obs_stride=stride,
                          pick_place_checkpoint=pick_place_checkpoint)
    else:  # bfloat16 compute on a GPU (presets.compute_dtype: mixed precision, issue 12)
        dl = DLANConfig(two_stream=TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights,
                                                   dtype=presets.compute_dtype(preset)))
        # docs/design-notes.md, issue 12 item 5 ("Acting runs each network only on the worlds
        # that use it"); push maps for the rows the loss reads, 4 rows per pass ("Only the
        # rows each pass needs": the fastest update an H200 timed, session 27)
        hc = HRLConfig(act_chunk=8, push_maps="needed",
                       updates_per_step=preset_updates_per_step(preset, task))
        base = HCLMConfig(train=HRLTrainConfig(dlan=dl, hrl=hc), num_envs=100,
                          obs_stride=1, pick_place_checkpoint=pick_place_checkpoint)
    return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})


def preset_updates_per_step(preset: str, task: str | None = None) -> float:
    """``updates_per_step`` of ``preset`` on ``task``: ``LONG_HORIZON_UPDATES_PER_STEP`` for the
    ``default`` preset on a ``LONG_HORIZON_TASKS`` task (clean or cluttered), else the preset's
    own (the cpu preset's 2, HRLConfig's 1 otherwise). Raises ValueError for an unknown task."""
    long_task = task is not None and tasks.clean_name(task) in LONG_HORIZON_TASKS
    if preset == "cpu":
        return CPU_UPDATES_PER_STEP
    if preset == "default" and long_task:
        return LONG_HORIZON_UPDATES_PER_STEP
    return HRLConfig.updates_per_step


def with_hrl(config: HCLMConfig, **hrl_overrides) -> HCLMConfig:
    """``config`` with ``train.hrl`` fields replaced (e.g. ``epochs=3``; None values ignored)."""
    kw = {k: v for k, v in hrl_overrides.items() if v is not None}
    return dataclasses.replace(config, train=dataclasses.replace(
        config.train, hrl=dataclasses.replace(config.train.hrl, **kw)))


def task_config(task_name: str, config: HCLMConfig, n_additional: int | None = None,
                extra_settings=()):
    """The task config of a run, built in one place: the task's default, then
    ``config.task_settings``, then ``n_additional`` grey cubes if given, then
    ``extra_settings`` (``task.KEY=VALUE``; ``experiments.evaluate --set``, which comes after
    ``--n-additional``). Raises ``overrides.OverrideError`` (a ValueError) for a setting the
    task's config cannot take, ValueError for ``n_additional`` on a clean task."""
    from hclm_jax import overrides

    cfg = overrides.apply({"task": tasks.default_config(task_name)},
                          list(config.task_settings))["task"]
    if n_additional is not None:
        if not task_name.startswith(tasks.CLUTTERED_PREFIX):
            raise ValueError(f"n_additional applies to cluttered tasks only, got {task_name!r}")
        cfg = dataclasses.replace(cfg, clutter=dataclasses.replace(cfg.clutter,
                                                                   n_additional=n_additional))
    return overrides.apply({"task": cfg}, list(extra_settings))["task"]


def evaluation_task(task_name, config, n_additional: int | None = None, task_settings=()
                    ) -> tuple:
    """The task that an evaluation of a saved run plays, built in one place for HCLM-family and
    RoManNet runs (``hrl_eval.evaluate_run``, ``romannet_train.evaluate_run``).

    Args:
      task_name: a task name, or a ``Task`` object (then ``n_additional`` and ``task_settings``
        must be empty: the object comes configured already).
      config: the run's config (any with a ``task_settings`` field).
      n_additional: grey cubes (``ClutterConfig.n_additional``; None: the task's default).
      task_settings: more ``task.KEY=VALUE`` settings, after the run's own and ``n_additional``.
    Returns:
      (task: the ``Task`` to build the env with, or the name when nothing changes the
      registered task; its name; grey cubes in the scene (0 on a clean task, None for a Task
      object); every task setting of the evaluation: the run's, then ``task_settings``).
    Raises:
      ValueError: ``n_additional`` or ``task_settings`` with a Task object, ``n_additional`` on
        a clean task, or a setting the task's config cannot take (``task_config``).
    """
    from hclm_jax.env.task import Task

    settings = (*config.task_settings, *task_settings)
    if isinstance(task_name, Task):
        if n_additional is not None or task_settings:
            raise ValueError("n_additional and task_settings apply to a task given by name; a "
                             "Task object comes configured already (build it with them, or pass "
                             "the name)")
        return task_name, task_name.name, None, settings
    cluttered = task_name.startswith(tasks.CLUTTERED_PREFIX)
    if n_additional is not None and not cluttered:
        raise ValueError(f"n_additional (grey cubes) applies to cluttered tasks only, got "
                         f"{task_name!r}: pass a cluttered-* task or leave --n-additional out")
    task_cfg = task_config(task_name, config, n_additional, task_settings)
    plain = n_additional is None and not settings
    task = task_name if plain else tasks.make(task_name, task_cfg)
    return task, task_name, int(task_cfg.clutter.n_additional) if cluttered else 0, settings


def saved_results(run_dir, kind: str, contents: str = "") -> tuple:
    """(checkpoint root, the parsed ``results.json``) of a finished run of ``kind`` (e.g.
    "HCLM", "RoManNet"), for evaluating it.

    ``contents`` says what the file gives the evaluation (it goes into the error message).
    Raises:
      checkpoints.CheckpointError: no checkpoint, or results.json missing or not valid JSON,
        with what to do.
    """
    import json
    from pathlib import Path

    root = checkpoints.checkpoint_root(Path(run_dir))
    path = root.parent / RESULTS_FILE
    why = f" (its results.json {contents})" if contents else ""
    if not path.exists():
        raise checkpoints.CheckpointError(
            f"{path} is missing: evaluate a finished {kind} run{why}, or finish it with --resume")
    try:
        saved = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise checkpoints.CheckpointError(
            f"{path} is corrupt ({e}): restore it from a copy, or rerun the run's training "
            "command with --resume, which tests the run again and rewrites the file") from e
    if not isinstance(saved, dict) or "task" not in saved:
        raise checkpoints.CheckpointError(
            f"{path} does not name the run's task, so it is not a finished {kind} run's "
            "results file: restore it from a copy, or rerun the run's training command with "
            "--resume, which tests the run again and rewrites the file")
    return root, saved


def task_object(task_name, config) -> tuple:
    """(the Task to build a run's env with, or None for the registered task by name; the task's
    name) of ``task_name`` (a name or a ``Task``) under ``config.task_settings`` (an
    ``HCLMConfig`` or any config with that field, e.g. ``RoManNetRunConfig``). A name with task
    settings is built with them (``task_config``); a Task object with task settings is refused
    (ValueError)."""
    from hclm_jax.env.task import Task

    task_obj = task_name if isinstance(task_name, Task) else None
    task_name = task_obj.name if task_obj is not None else task_name
    if task_obj is not None and config.task_settings:
        raise ValueError(f"task_settings {list(config.task_settings)} apply to a task given by "
                         "name; a Task object comes configured already (build it with the "
                         "settings, or pass the name)")
    if task_obj is None and config.task_settings:
        task_obj = tasks.make(task_name, task_config(task_name, config))
    return task_obj, task_name


def with_settings(config: HCLMConfig, settings, task_name: str) -> HCLMConfig:
    """``config`` with ``--set`` settings: ``task.*`` ones join ``task_settings`` (checked
    against ``task_name``'s config), the others override HCLMConfig fields. Raises
    ``overrides.OverrideError`` naming the bad key."""
    from hclm_jax import overrides

    settings = list(settings)
    on_task = [x for x in settings if overrides.split(x)[0].split(".")[0] == "task"]
    config = dataclasses.replace(config, task_settings=(*config.task_settings, *on_task))
    task_config(task_name, config)  # a bad task setting fails here, before any work
    return overrides.apply(config, [x for x in settings if x not in on_task])


def config_from_checkpoint(directory) -> HCLMConfig:
    """An ``HCLMConfig`` rebuilt from a run's ``checkpoints/config.json`` (budget fields take
    their defaults)."""
    saved = dict(checkpoints.load_config(directory))
    saved.pop("task", None)  # ``run_hclm`` records the task beside the config
    return checkpoints.from_jsonable(HCLMConfig, saved)


# -- the whole pipeline (body of ``python -m experiments.train --method hclm``) ------------------

# ``experiments.train --ablation NAME``: HRLConfig overrides of the paper's Table IV ablations
# ("alternating": HCLM's push option under the alternating high level of RoManNet-demo).
ABLATIONS = {"no-tsus": {"use_tsus": False}, "no-seq": {"use_seq": False},
             "no-hierarchy": {"high_level": "implicit-greedy"},
             "alternating": {"high_level": "alternating"}}
_HIGH_LEVEL_SUFFIX = {"learned": "", "implicit-greedy": "-no-hierarchy",
                      "alternating": "-alternating"}


HRL_METHODS = ("hclm", "romannet-demo", "romannet-demo-two-stream")
# The BC method whose run each HRL method's option is by default (``run_pipeline`` trains it at
# ``runs/<clean task>-<method>`` when missing).
OPTION_METHOD = {"hclm": "two-stream", "romannet-demo": "romannet-bc",
                 "romannet-demo-two-stream": "two-stream"}


def as_method(config: HCLMConfig, method: str) -> HCLMConfig:
    """``config`` turned into an HRL method of ``HRL_METHODS``.

    - ``hclm``: unchanged.
    - ``romannet-demo`` (paper V-B, DESIGN section 9): RoManNet's pick and place GR-ConvNets
      trained by BC on the clean task's demos as the frozen option (``option_network =
      "grconvnet"``, a ``--method romannet-bc`` run), the alternating high level, and a
      GR-ConvNet push network (``DLANConfig.push_network``; width 32 as RoManNet, or the
      preset's DLAN width at a reduced resolution) trained by Q-learning with RoManNet's TPG
      target (``hrl_config.TPG_CONFIG``). Ours: RoManNet's LAE exploration is not modelled
      (pushes explore with HCLM's epsilon schedule).
    - ``romannet-demo-two-stream`` (ours, not the paper's): ``romannet-demo``'s high level and
      push network with HCLM's two-stream Transporter option (``option_network =
      "transporter"``), so that the option's share of a difference can be told apart.
    """
    if method not in HRL_METHODS:
        raise ValueError(f"unknown HRL method {method!r}; valid: {', '.join(HRL_METHODS)}")
    if method == "hclm":
        return config
    width = 32 if config.obs_stride == 1 else config.train.dlan.two_stream.depth_width
    dl = dataclasses.replace(config.train.dlan, push_network="grconvnet",
                             grconvnet=dataclasses.replace(config.train.dlan.grconvnet, width=width))
    hc = dataclasses.replace(config.hrl, high_level="alternating", seq=TPG_CONFIG)
    option = "grconvnet" if method == "romannet-demo" else "transporter"
    return dataclasses.replace(config, train=dataclasses.replace(config.train, dlan=dl, hrl=hc),
                               option_network=option)


def method_name(config: HCLMConfig, option_name: str = "") -> str:
    """``hclm``, or with the suffixes of the ablations of Table IV: ``-no-hierarchy``,
    ``-alternating``, ``-no-tsus``, ``-no-seq``, ``-original-transporter`` (the option is a BC
    run of ``--method transporter``), ``-grconvnet-option`` (RoManNet-demo's GR-ConvNet option);
    ``romannet-demo`` for ``as_method(c, "romannet-demo")`` and ``romannet-demo-two-stream`` for
    its high level and push network with a Transporter-family option."""
    hc = config.hrl
    option = "-original-transporter" if option_name.startswith("bc transporter") else ""
    if (config.train.dlan.push_network == "grconvnet" and hc.high_level == "alternating"
            and hc.seq == TPG_CONFIG):
        two_stream = config.option_network == "transporter" and not option
        return "romannet-demo" + ("-two-stream" if two_stream else "") + option
    if config.option_network == "grconvnet":
        option = "-grconvnet-option"
    grconv = "-grconvnet" if config.train.dlan.push_network == "grconvnet" else ""
    tpg = "-tpg" if hc.use_seq and hc.seq.region == "square" else ""
    tsus = "" if hc.use_tsus or not hc.learns_high_level else "-no-tsus"
    return ("hclm" + _HIGH_LEVEL_SUFFIX[hc.high_level] + tsus + ("" if hc.use_seq else "-no-seq")
            + grconv + tpg + option)


def clean_task_name(task_name: str) -> str:
    """``cluttered-X`` -> ``X`` (the task whose BC pick&place option HCLM freezes)."""
    p = tasks.CLUTTERED_PREFIX
    return task_name[len(p):] if task_name.startswith(p) else task_name
