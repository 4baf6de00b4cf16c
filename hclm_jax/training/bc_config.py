"""Settings of a BC run of the pick and place options: ``TrainConfig``, the network of each
method and preset (``network_config``) and the presets (``preset_config``; issue 4, DESIGN
section 8). ``bc_train`` re-exports every name.
"""
from __future__ import annotations

import dataclasses
import math

from hclm_jax import config_checks as check
from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.networks.resnet import ResNet43Config
from hclm_jax.networks.transporter import TransporterConfig
from hclm_jax.networks.two_stream import TwoStreamConfig
from hclm_jax.training import checkpoints, presets
from hclm_jax.training.presets import PRESETS

METHODS = ("transporter", "two-stream")
BEST_METRIC = "eval/success_rate"


def seed_metric(seed: int) -> str:
    """The validation success of seed ``seed`` of a several-seed run (``TrainConfig.seeds``):
    the metric that ranks that seed's own checkpoints (its best step)."""
    return f"eval/seed_{int(seed)}/success_rate"


CPU_WIDTH = 16  # network width of the ``cpu`` preset (docs/design-notes.md "cpu preset")
# Adam step of the ``cpu`` preset: 10x Ravens' 1e-4, for 20x fewer updates of a 4x narrower net
# (at 1e-4 a Transporter reached 66 % on block-insertion in 2000 updates; measured in
# docs/design-notes.md "cpu preset").
CPU_LEARNING_RATE = 1e-3
TRANSITION_KEYS = ("rgb", "height", "p0", "p1", "rot")


# -- config ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """BC run settings.

    Attributes:
      task: clean task name (``hclm_jax.env.tasks.names()``); validation and test run on it.
      method: "transporter" (ResNet43 backbone) or "two-stream" (HCLM's two-stream backbone).
      network: pick/place network settings (backbone must match ``method``).
      bc: learning rate (Ravens/paper 1e-4) and augmentation.
      n_demos: demo episodes trained on (the first ``n_demos`` of the dataset). Paper/Ravens: 100.
      steps: BC updates of each net.
      batch_size: transitions per update (Ravens: 1).
      log_every: updates per jitted chunk; train metrics are written after each chunk.
      eval_every: updates between validations (and checkpoints); a multiple of ``log_every``.
      eval_episodes: validation episodes (validation seeds) per validation; 0 skips validation
        and the latest checkpoint is also the best. DESIGN: 100.
      test_episodes: test episodes (test seeds) of the final test. Paper: 100.
      rollout_batch_size: episodes run at once in validation and test (worlds stepped
        together; results do not depend on it, ``rollout.episode_loop``). Default 100, all of
        a validation's or test's episodes in one wave (ours; 50 until session 34: one H100
        steps 100 worlds in 0.464 s against 0.436 s for 64, so a wave of 100 halves the
        validation's env time; docs/design-notes.md "BC validations in one wave").
      seed: seed of parameter init, batch sampling and augmentation.
      seeds: several seeds trained in one run (ours; issue 16 item 2): each seed's parameters,
        optimizer state and sampling keys are those of a run with ``seed`` = that seed, held
        along a leading seed axis and updated by one vmapped update; every seed is validated
        and tested on the same episodes. Empty (default): the one ``seed``. Overrides ``seed``
        when given; at least two distinct seeds.
      time_budget_s: wall-clock seconds of training (this process, compilation included) after
        which the run validates, checkpoints and stops early, before ``steps``; the test still
        runs. 0 (default) = no budget. Ours, for fixed-length GPU sessions.
      scan_chunks: run each chunk of ``log_every`` updates as one ``lax.scan`` program (True)
        or as a Python loop of jitted updates (False, default: XLA:CPU ran the update 6.7x
        slower inside a scan; ``make_chunk_fn``). Both draw the same batches. Ours.
      preset: the name of the preset the settings started from (``preset_config``; "custom"
        otherwise): a label for results.json and the report, nothing reads it.
      compare_untrained: after the test, also run the untrained networks (the run's initial
        weights) on the same test episodes, so that results.json and the CLI say what training
        changed. Ours; on in the ``cpu`` preset.
    """

    task: str = "block-insertion"
    method: str = "transporter"
    network: TransporterConfig = dataclasses.field(default_factory=TransporterConfig)
    bc: bc.BCConfig = dataclasses.field(default_factory=bc.BCConfig)
    n_demos: int = 100
    steps: int = 6000
    batch_size: int = 8
    log_every: int = 100
    eval_every: int = 1000
    eval_episodes: int = 100
    test_episodes: int = 100
    rollout_batch_size: int = 100
    seed: int = 0
    seeds: tuple[int, ...] = ()
    time_budget_s: float = 0.0
    scan_chunks: bool = False
    preset: str = "custom"
    compare_untrained: bool = False

    def __post_init__(self):
        check.instance_of(self, "preset", str)
        for name in ("scan_chunks", "compare_untrained"):
            check.boolean(self, name)
        check.one_of(self, "method", METHODS)
        want = "resnet43" if self.method == "transporter" else "two_stream"
        check.require(self, "network.backbone", self.network.backbone == want,
                      f"{want!r} for method {self.method!r}", self.network.backbone)
        check_schedule(self)
        seeds = self.seeds
        check.require(self, "seeds", isinstance(seeds, tuple) and (not seeds or (
            len(seeds) >= 2 and len(set(seeds)) == len(seeds)
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in seeds))),
            "a tuple of two or more distinct non-negative ints, or () for the one seed", seeds)

    @property
    def run_seeds(self) -> tuple[int, ...]:
        """The seeds this run trains: ``seeds``, or ``(seed,)``."""
        return self.seeds or (self.seed,)

    def checkpoint_config(self) -> dict:
        """What a checkpoint must agree with to be resumed or evaluated: everything that
        defines the networks, the optimizer and the data (not the step budget or eval sizes),
        and the preset's name (so that an evaluation of the checkpoint can label its result)."""
        keep = ("task", "method", "network", "bc", "n_demos", "batch_size", "seed", "preset")
        if self.seeds:  # only then: single-seed checkpoints keep their config.json
            keep += ("seeds",)
        return {k: checkpoints.to_jsonable(getattr(self, k)) for k in keep}


def check_schedule(config) -> None:
    """``check``-style errors for the data and schedule fields that every BC run config has
    (``TrainConfig``'s, and ``romannet_bc_train.RoManNetBCConfig``'s, which mean the same)."""
    for name in ("n_demos", "steps", "batch_size", "log_every", "eval_every",
                 "rollout_batch_size"):
        check.positive_int(config, name)
    for name in ("eval_episodes", "test_episodes", "seed"):
        check.non_negative_int(config, name)
    check.real(config, "time_budget_s", 0, unit="s", note="0: no budget")
    for name in ("eval_every", "steps"):
        check.require(config, name, getattr(config, name) % config.log_every == 0,
                      f"a multiple of log_every ({config.log_every})")


def network_config(method: str, preset: str = "default", clip_weights: str | None = None,
                   image_shape=workspace.IMAGE_SHAPE) -> TransporterConfig:
    """Network settings of a method and preset.

    ``default`` uses the published widths (ResNet43 width 64; two-stream: CLIP RN50 if
    ``clip_weights`` is given, else the lighter RGB encoder of width 32, decoder 64, depth 64).
    ``small`` uses width 4 everywhere and a 16 x 16 place crop (pad 8) instead of Ravens'
    64 x 64 (pad 32): a smoke run, not a model. ``cpu`` (a real model for a 2-core CPU,
    chosen by measurement: docs/design-notes.md "cpu preset") keeps the structure (two streams,
    36 place rotations, transport crop correlation) at half resolution (``downsample=2``: 160 x 80
    pixels of 6.25 mm, so the 32 x 32 crop, pad 16, covers Ravens' 20 cm crop), width 16
    everywhere, and the FFT correlation (``correlation="fft"``). The transport cross-correlation costs
    (H + 2 pad)(W + 2 pad) crop^2 K R multiply-adds per sample (38 GFLOP forward at 64 x 64 and
    36 rotations), minutes per update on a loaded 2-core CPU; 16 x 16 cuts it 16-fold.
    ``default`` computes the correlation by FFT too: the same sum in float32
    (``transporter.cross_correlate_fft``), and on one H100 the Transporter BC update ran 4.7x
    faster with it than with the 64 x 64-kernel convolution (24.0 against 5.05 updates/s,
    two-stream 10.3 against 4.7; docs/results.md session 25). ``small`` keeps Ravens' "conv"
    (the smoke preset, which also keeps that path exercised).
    On a GPU the ``default`` preset computes in bfloat16 (float32 parameters and losses); a
    "conv" correlation runs at the backend's default precision (``presets.compute_dtype``,
    ``presets.correlation_precision``; issue 12 item 3).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    use_clip = clip_weights is not None
    if preset == "small":
        resnet = ResNet43Config(width=4)
        ts = TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights, rgb_width=4,
                             decoder_width=4, depth_width=4)
    elif preset == "cpu":
        resnet = ResNet43Config(width=CPU_WIDTH)
        ts = TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights, rgb_width=CPU_WIDTH,
                             decoder_width=CPU_WIDTH, depth_width=CPU_WIDTH)
    else:
        dtype = presets.compute_dtype(preset)
        resnet = ResNet43Config(dtype=dtype)
        ts = TwoStreamConfig(use_clip=use_clip, clip_weights=clip_weights, dtype=dtype)
    backbone = "resnet43" if method == "transporter" else "two_stream"
    crop = {"small": {"crop_size": 16, "pad": 8},
            "cpu": {"crop_size": 32, "pad": 16, "downsample": 2, "correlation": "fft"},
            "default": {"correlation": "fft"}}[preset]
    return TransporterConfig(backbone=backbone, resnet=resnet, two_stream=ts,
                             image_shape=tuple(image_shape),
                             correlation_precision=presets.correlation_precision(), **crop)


def preset_config(preset: str = "default", task: str = "block-insertion",
                  method: str = "transporter", clip_weights: str | None = None,
                  **overrides) -> TrainConfig:
    """``TrainConfig`` of a preset, with field overrides (None values are ignored).

    - ``default`` (one GPU): 100 demos, 6000 updates at batch 8 (48k samples, about Ravens'
      40k iterations at batch 1), validation of 100 episodes every 1000 updates, test of 100,
      Adam over one flat vector per network (``BCConfig.flat_optimizer``: the same updates;
      19.0 against 13.1-17.6 updates/s for the two-stream on one H100, session 37).
    - ``small`` (CPU smoke run): width-4 networks, 2 demos, 20 updates at batch 2, validation
      of 2 episodes every 10 updates, test of 2 episodes.
    - ``cpu`` (a real run on a 2-core CPU, about 20-30 minutes with demos and test): the ``cpu``
      networks, 10 demos, Adam lr ``CPU_LEARNING_RATE`` (1e-3), batch 1 (Ravens'), 2000
      updates (transporter) or 1500 (two-stream, 1.7x the cost per update), validation of 20
      episodes every 500 updates, test of 100, episodes one at a time (batch 1 is the fastest
      on CPU), and the untrained networks on the same test episodes.
    """
    net = network_config(method, preset, clip_weights)
    overrides = {"preset": preset, **overrides}
    if preset == "cpu":
        base = TrainConfig(task=task, method=method, network=net, n_demos=10,
                           bc=bc.BCConfig(learning_rate=CPU_LEARNING_RATE),
                           steps=2000 if method == "transporter" else 1500, batch_size=1,
                           log_every=100, eval_every=500, eval_episodes=20, test_episodes=100,
                           rollout_batch_size=1, compare_untrained=True)
    elif preset == "small":
        base = TrainConfig(task=task, method=method, network=net, n_demos=2, steps=20,
                           batch_size=2, log_every=10, eval_every=10, eval_episodes=2,
                           test_episodes=2, rollout_batch_size=2)
    else:
        base = TrainConfig(task=task, method=method, network=net,
                           bc=bc.BCConfig(flat_optimizer=True))
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if "log_every" not in overrides and ("steps" in overrides or "eval_every" in overrides):
        # Keep the chunking valid for any step budget and validation period: chunks divide both.
        steps = overrides.get("steps", base.steps)
        eval_every = min(overrides.get("eval_every", base.eval_every), steps)
        log_every = math.gcd(math.gcd(base.log_every, steps), eval_every)
        overrides.update(log_every=log_every,
                         eval_every=max(eval_every - eval_every % log_every, log_every))
    return dataclasses.replace(base, **overrides)


def config_from_checkpoint(directory) -> TrainConfig:
    """A ``TrainConfig`` rebuilt from a checkpoint directory's ``config.json`` (step budget and
    evaluation sizes take their defaults)."""
    return checkpoints.from_jsonable(TrainConfig, checkpoints.load_config(directory))
