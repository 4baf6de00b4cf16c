"""Train pick/place options by behaviour cloning, or HCLM and its baselines, and test them.

    python -m experiments.train --task block-insertion --method transporter|two-stream|romannet-bc
        [--demos N] [--steps S] [--batch-size B] [--run-dir DIR] [--data-dir DIR]
        [--preset small|cpu|default] [--clip-weights FILE] [--test-episodes N] [--resume]
        [--time-budget MINUTES] [--seeds 0,1,2]
    python -m experiments.train --task cluttered-block-insertion
        [--method hclm|romannet-demo|romannet-demo-two-stream]
        [--ablation no-hierarchy|no-tsus|no-seq|alternating] [--options bc|oracle]
        [--option-checkpoint DIR] [--epochs N] [--preset small|cpu|default] ...
    python -m experiments.train --task cluttered-block-insertion --method romannet
        [--epochs N] [--preset small|cpu|default] ...   (RoManNet: push, pick and place by RL)
    ... [--set KEY=VALUE ...] [--list-settings]   (any field of the run's typed config)

(issues 4, 5 and 13; DESIGN sections 8 and 9). On a cluttered task the pipeline collects demos
and trains the clean task's BC option first when they are missing: two-stream for hclm and
romannet-demo-two-stream (RoManNet-demo's high level and push net with HCLM's option; ours),
RoManNet's pick and place GR-ConvNets (--method romannet-bc) for romannet-demo.

Collects N oracle demos into DATA_DIR/TASK-N first if that dataset is missing, trains by BC
with periodic validation on validation seeds (the best checkpoint by validation success is
kept), then tests the best checkpoint on test seeds and writes RUN_DIR/results.json beside
RUN_DIR/metrics.jsonl and RUN_DIR/checkpoints/. ``--resume`` continues a killed run from its
latest checkpoint. SIGTERM or Ctrl-C stops a run at the next safe point (never inside a
checkpoint write) with one line naming its last checkpoint and the command that continues it,
exit code 128 + the signal's number (143 for SIGTERM). Without ``--clip-weights`` the
two-stream RGB stream is the lighter encoder trained from scratch (results.json says so). Exit
code 2: bad arguments.

Imports of the package are deferred into the functions that need them, so that ``--help`` and
argument errors do not wait for the networks and the training code; the one package module
they load is ``hclm_jax.env.tasks`` for the task list (it starts MuJoCo-MJX and JAX).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard, before JAX starts)
from hclm_jax import overrides as hclm_overrides
from experiments.cli_types import non_negative_int, positive_float, positive_int

ROMANNET_BC = "romannet-bc"  # = romannet_bc_train.METHOD: RoManNet-demo's GR-ConvNets by BC
BC_METHODS = ("transporter", "two-stream", ROMANNET_BC)
# = hrl_train.HRL_METHODS (not imported: JAX starts late)
HRL_METHODS = ("hclm", "romannet-demo", "romannet-demo-two-stream")
RL_METHODS = ("romannet",)  # every primitive by RL, no BC option (romannet_train)




def parse_args(argv=None) -> argparse.Namespace:
    from hclm_jax.env import tasks

    methods = tuple(RUNNERS)
    p = argparse.ArgumentParser(prog="python -m experiments.train", description=__doc__.split("\n")[0])
    p.add_argument("--task", required=True, help="task name: " + ", ".join(tasks.names()))
    p.add_argument("--method", default=None,
                   help="method: " + ", ".join(methods) + " (default: hclm for cluttered tasks, "
                        "two-stream for clean ones)")
    p.add_argument("--preset", default="default", choices=("small", "cpu", "default"),
                   help="small: CPU smoke run (minutes, learns nothing); cpu: a real run sized for "
                        "a 2-core CPU (half resolution, width 16); default: the paper's sizes, "
                        "one GPU (see bc_train.preset_config, hrl_train.preset_config)")
    p.add_argument("--demos", type=positive_int, default=None, help="demo episodes (default: preset's)")
    p.add_argument("--steps", type=positive_int, default=None, help="BC updates (default: preset's)")
    p.add_argument("--batch-size", type=positive_int, default=None, help="transitions per update")
    p.add_argument("--eval-every", type=positive_int, default=None, help="updates between validations")
    p.add_argument("--eval-episodes", type=non_negative_int, default=None, help="validation episodes")
    p.add_argument("--test-episodes", type=non_negative_int, default=None, help="test episodes (default 100)")
    p.add_argument("--rollout-batch-size", type=positive_int, default=None, help="episodes run at once")
    p.add_argument("--seed", type=non_negative_int, default=None, help="training seed")
    p.add_argument("--seeds", default=None, metavar="S,S,...",
                   help="--method transporter, two-stream or an HRL method (hclm, "
                        "romannet-demo...): train these seeds in one run (independent weights, "
                        "optimizer states, batches and, for HRL, replays, worlds and exploration; "
                        "one vmapped update; each validated and tested on the same episodes; HRL "
                        "seeds in RUN_DIR/seed_S); results.json reports each seed and the mean "
                        "and std (default: the one --seed)")
    p.add_argument("--learning-rate", type=positive_float, default=None,
                   help="Adam step size of BC (bc.learning_rate) or of DLAN (hrl.learning_rate), "
                        "SGD step size of RoManNet (algo.learning_rate); "
                        "default: the preset's")
    p.add_argument("--run-dir", default=None, help="run directory (default runs/TASK-METHOD)")
    p.add_argument("--data-dir", default="data/demos", help="where demo datasets live")
    p.add_argument("--clip-weights", default=None, help="CLIP RN50 .npz for --method two-stream or hclm")
    p.add_argument("--options", choices=("bc", "oracle"), default="bc",
                   help="hclm's pick&place option: bc = two-stream Transporter trained by BC on the "
                        "clean task (trained first if missing; default), oracle = the task's scripted "
                        "oracle (an ablation, and a quick CPU run)")
    p.add_argument("--epochs", type=positive_int, default=None, help="hclm or romannet epochs (default: preset's)")
    p.add_argument("--option-checkpoint", default=None, metavar="DIR",
                   help="hclm / romannet-demo(-two-stream): use this BC run of the clean task as "
                        "the pick&place option instead of runs/<clean task>-two-stream (hclm; "
                        "e.g. a --method transporter run: the paper's 'HCLM with original "
                        "Transporter') or runs/<clean task>-romannet-bc (romannet-demo: a "
                        "--method romannet-bc run)")
    p.add_argument("--ablation", choices=("no-hierarchy", "no-tsus", "no-seq", "alternating"),
                   default=None,
                   help="hclm ablation of the paper's Table IV: no-hierarchy (no learned high "
                        "level: the larger of the push Q maximum and the pick option's confidence "
                        "chooses), no-tsus (every transition updates the high level), no-seq (push "
                        "target on the executed pixel only); alternating (pick&place and learned "
                        "push alternate, RoManNet-demo's high level)")
    p.add_argument("--time-budget", type=positive_float, default=None, metavar="MINUTES",
                   help="stop each training phase (BC updates; HCLM epochs) early after this many "
                        "minutes, validate and checkpoint, then test as usual (default: no limit)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of the run's typed config after the preset and the flags "
                        "above, dotted: BC e.g. bc.learning_rate=3e-4, steps=3000; HCLM e.g. "
                        "train.hrl.replay.batch_size=8, train.hrl.gamma=0.9, and the task's own "
                        "config, e.g. task.clutter.layout=pile (repeatable; --list-settings "
                        "prints every key)")
    p.add_argument("--list-settings", action="store_true",
                   help="print the settable keys of this --method's config and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    if args.task not in tasks.names():
        p.error(f"unknown task {args.task!r}; valid tasks: {', '.join(tasks.names())}")
    if args.method is None:
        args.method = "hclm" if args.task.startswith(tasks.CLUTTERED_PREFIX) else "two-stream"
    if args.method not in methods:
        p.error(f"unknown method {args.method!r}; valid methods: {', '.join(methods)}")
    if args.clip_weights is not None and args.method not in ("two-stream",) + HRL_METHODS:
        p.error("--clip-weights applies to --method two-stream, hclm or romannet-demo only")
    if args.clip_weights is not None:
        _check_clip_weights(p, args.clip_weights)
    if args.task.startswith(tasks.CLUTTERED_PREFIX) and args.method in BC_METHODS:
        p.error(f"--method {args.method} trains pick/place by BC on clean tasks; got {args.task!r}")
    if args.ablation is not None and args.method != "hclm":
        p.error("--ablation applies to --method hclm only")
    if args.option_checkpoint is not None and (args.method not in HRL_METHODS
                                               or args.options == "oracle"):
        p.error("--option-checkpoint applies to --method " + ", ".join(HRL_METHODS)
                + " with --options bc only")
    if args.method in RL_METHODS and (args.options == "oracle" or args.demos is not None
                                      or args.steps is not None):
        p.error(f"--method {args.method} trains every primitive by RL: no --options oracle, "
                "--demos or --steps")
    if args.method in HRL_METHODS + RL_METHODS and not args.task.startswith(tasks.CLUTTERED_PREFIX):
        p.error(f"--method {args.method} trains on cluttered tasks (cluttered-...); got {args.task!r}")
    args.seed_list = None
    if args.seeds is not None:
        if args.method not in ("transporter", "two-stream") + HRL_METHODS:
            p.error("--seeds applies to --method transporter, two-stream, "
                    + ", ".join(HRL_METHODS) + " only")
        if args.seed is not None:
            p.error("give --seed or --seeds, not both")
        try:
            args.seed_list = tuple(int(v) for v in args.seeds.split(","))
        except ValueError:
            p.error(f"--seeds must be comma-separated non-negative ints, got {args.seeds!r}")
        if any(v < 0 for v in args.seed_list) or len(set(args.seed_list)) != len(args.seed_list):
            p.error(f"--seeds must be distinct non-negative ints, got {args.seeds!r}")
    _check_settings(p, args)
    if args.option_checkpoint is not None:
        _check_option_checkpoint(p, args)
    return args


def _check_option_checkpoint(p: argparse.ArgumentParser, args) -> None:
    """Read ``--option-checkpoint``'s config before any work, so that a missing run, one of the
    wrong method (romannet-demo needs a romannet-bc run, the others a Transporter-family run)
    or of another task is one clear line (exit 2)."""
    from hclm_jax.training import hrl_train

    network = _hrl_config(args, args.option_checkpoint).option_network
    try:
        hrl_train.check_option_checkpoint(args.option_checkpoint, args.task, network)
    except ValueError as e:
        p.error(f"--option-checkpoint: {e}")


def _check_settings(p: argparse.ArgumentParser, args) -> None:
    """Apply ``--set`` to the run's config once before any work, so that an unknown key or a bad
    value is one clear line (exit 2) and leaves no run directory behind."""
    try:
        if args.method == ROMANNET_BC:
            cfg = _romannet_bc_config(args)
        elif args.method in BC_METHODS:
            cfg = _bc_config(args)
        elif args.method in RL_METHODS:
            cfg = _romannet_config(args)
        else:
            cfg = _hrl_config(args, "checkpoint")
    except hclm_overrides.OverrideError as e:
        p.error(f"--set: {e}")
    if args.list_settings:
        paths = hclm_overrides.field_paths(cfg)
        if args.method not in BC_METHODS:
            from hclm_jax.env import tasks  # HCLM and RoManNet runs also take task settings

            paths = [x for x in paths if not x.startswith("task_settings")] + \
                hclm_overrides.field_paths({"task": tasks.default_config(args.task)})
        print("\n".join(paths))
        p.exit(0)


def _check_clip_weights(p: argparse.ArgumentParser, path: str) -> None:
    """Read and convert ``--clip-weights`` before any work (a second for RN50), so that a missing
    or wrong file is one clear line and leaves no run directory behind."""
    from hclm_jax.networks import clip_rn50

    try:
        clip_rn50.load_trunk_variables(path)
    except (OSError, ValueError) as e:
        p.error(f"--clip-weights: {e} (leave out --clip-weights to train without CLIP)")


def _budget_s(args) -> float | None:
    return None if args.time_budget is None else 60.0 * args.time_budget


def _bc_config(args):
    from hclm_jax.training import bc_train

    overrides = dict(n_demos=args.demos, steps=args.steps, batch_size=args.batch_size,
                     eval_episodes=args.eval_episodes, test_episodes=args.test_episodes,
                     rollout_batch_size=args.rollout_batch_size, seed=args.seed,
                     eval_every=args.eval_every, time_budget_s=_budget_s(args))
    seeds = getattr(args, "seed_list", None)
    if seeds and len(seeds) == 1:  # one seed: the one-seed run of it
        overrides["seed"] = seeds[0]
    elif seeds:
        overrides["seeds"] = seeds
    cfg = bc_train.preset_config(args.preset, args.task, args.method, args.clip_weights, **overrides)
    if args.learning_rate is not None:
        cfg = dataclasses.replace(cfg, bc=dataclasses.replace(cfg.bc, learning_rate=args.learning_rate))
    return hclm_overrides.apply(cfg, args.settings)


def _romannet_bc_config(args):
    """The ``RoManNetBCConfig`` of a ``--method romannet-bc`` run: preset, flags, then ``--set``."""
    from hclm_jax.training import romannet_bc_train

    cfg = romannet_bc_train.preset_config(
        args.preset, args.task, n_demos=args.demos, steps=args.steps, batch_size=args.batch_size,
        eval_episodes=args.eval_episodes, test_episodes=args.test_episodes,
        rollout_batch_size=args.rollout_batch_size, seed=args.seed, eval_every=args.eval_every,
        time_budget_s=_budget_s(args))
    if args.learning_rate is not None:
        cfg = dataclasses.replace(cfg, bc=dataclasses.replace(cfg.bc, learning_rate=args.learning_rate))
    return hclm_overrides.apply(cfg, args.settings)


def _hrl_config(args, pick_place_checkpoint):
    """The HCLMConfig of an HRL run: preset, flags, ablation, method, then ``--set``; the same
    steps as ``hrl_train.run_pipeline``."""
    from hclm_jax.training import hrl_train

    cfg = hrl_train.preset_config(args.preset, pick_place_checkpoint, args.clip_weights,
                                  args.task, progress=not args.no_progress,
                                  time_budget_s=_budget_s(args), **_seed_fields(args))
    cfg = hrl_train.with_hrl(cfg, epochs=args.epochs, test_episodes=args.test_episodes,
                             validation_episodes=args.eval_episodes,
                             learning_rate=args.learning_rate,
                             **hrl_train.ABLATIONS.get(args.ablation, {}))
    return hrl_train.with_settings(hrl_train.as_method(cfg, args.method), args.settings, args.task)


def _seed_fields(args) -> dict:
    """``seed`` (``--seed``, or ``--seeds`` of one seed) or ``seeds`` (``--seeds`` of several)
    of an HRL run's config."""
    seeds = getattr(args, "seed_list", None)
    if seeds and len(seeds) > 1:
        return {"seeds": seeds}
    return {"seed": seeds[0] if seeds else args.seed}


def _romannet_config(args):
    """The ``RoManNetRunConfig`` of a ``--method romannet`` run: preset, flags, then ``--set``."""
    from hclm_jax.training import romannet_train

    cfg = romannet_train.preset_config(args.preset, progress=not args.no_progress, seed=args.seed,
                                       time_budget_s=_budget_s(args), epochs=args.epochs,
                                       test_episodes=args.test_episodes,
                                       validation_episodes=args.eval_episodes)
    if args.learning_rate is not None:
        cfg = dataclasses.replace(cfg, algo=dataclasses.replace(cfg.algo,
                                                                learning_rate=args.learning_rate))
    from hclm_jax.training import hclm_config  # task.* join task_settings, as for HCLM

    return hclm_config.with_settings(cfg, args.settings, args.task)


def _run_dir(args):
    """The run directory of ``args`` (``--run-dir``, else runs/TASK-METHOD[-ABLATION][-OPTION])."""
    if args.run_dir:
        return Path(args.run_dir)
    if args.method in BC_METHODS:
        return Path(f"runs/{args.task}-{args.method}")
    suffix = (f"-{args.ablation}" if args.ablation else "") + (
        f"-{Path(args.option_checkpoint).name}" if args.option_checkpoint else "")
    return Path(f"runs/{args.task}-{args.method}{suffix}")


def run_bc(args) -> int:
    from hclm_jax.training import bc_train, romannet_bc_train

    if args.method == ROMANNET_BC:
        config, run = _romannet_bc_config(args), romannet_bc_train.run_experiment
    else:
        config, run = _bc_config(args), bc_train.run_experiment
    run_dir = _run_dir(args)
    dataset = bc_train.default_dataset_path(args.data_dir, args.task, config.n_demos)
    results = run(config, run_dir, dataset, resume=args.resume, progress=not args.no_progress)
    print(json.dumps({k: results[k] for k in ("task", "method", "test_success_rate",
                                              "test_mean_episode_length", "test_episodes",
                                              "best_step", "steps_done", "stopped_by_time_budget",
                                              "clip_weights_used", "device",
                                              "wall_time_s")}, indent=1))
    if "per_seed" in results:
        print(json.dumps({k: results[k] for k in ("seeds", "test_success_rate_mean",
                                                  "test_success_rate_std")}, indent=1))
    print(f"wrote {run_dir / 'results.json'}")
    print(results["summary"])
    return 0


def run_hrl(args) -> int:
    from hclm_jax.training import hrl_train

    run_dir = _run_dir(args)
    progress = not args.no_progress
    ablation = hrl_train.ABLATIONS.get(args.ablation, {})
    if args.options == "oracle":
        results = hrl_train.run_hclm(args.task, _hrl_config(args, None), run_dir,
                                     pick_place_policy="oracle", resume=args.resume)
    else:
        results = hrl_train.run_pipeline(
            args.task, args.preset, run_dir=run_dir, data_dir=args.data_dir,
            clip_weights=args.clip_weights, resume=args.resume, progress=progress,
            **_seed_fields(args), epochs=args.epochs, test_episodes=args.test_episodes,
            time_budget_s=_budget_s(args), bc_time_budget_s=_budget_s(args), **ablation,
            pick_place_checkpoint=args.option_checkpoint,
            validation_episodes=args.eval_episodes, learning_rate=args.learning_rate,
            method=args.method, settings=args.settings)
    print(json.dumps({k: results.get(k) for k in ("task", "method", "test_success_rate",
                                                  "test_mean_episode_length", "test_episodes",
                                                  "best_epoch", "epochs", "stopped_by_time_budget",
                                                  "clip_weights_used",
                                                  "pick_place_option", "device", "wall_time_s")},
                     indent=1))
    if "per_seed" in results:
        print(json.dumps({k: results[k] for k in ("seeds", "test_success_rate_mean",
                                                  "test_success_rate_std")}, indent=1))
    print(f"wrote {run_dir / 'results.json'}")
    print(results["summary"])
    return 0


def run_rl(args) -> int:
    from hclm_jax.training import romannet_train

    run_dir = _run_dir(args)
    results = romannet_train.run_romannet(args.task, _romannet_config(args), run_dir,
                                          resume=args.resume)
    print(json.dumps({k: results.get(k) for k in ("task", "method", "test_success_rate",
                                                  "test_mean_episode_length", "test_episodes",
                                                  "best_epoch", "epochs", "stopped_by_time_budget",
                                                  "device", "wall_time_s")}, indent=1))
    print(f"wrote {run_dir / 'results.json'}")
    print(results["summary"])
    return 0


# --method -> runner.
RUNNERS = {"transporter": run_bc, "two-stream": run_bc, ROMANNET_BC: run_bc, "hclm": run_hrl,
           "romannet-demo": run_hrl, "romannet-demo-two-stream": run_hrl, "romannet": run_rl}


def stopped_message(args, argv, signal_name: str) -> str:
    """What a run stopped by a signal prints: its last complete checkpoint, and the command
    (``argv`` with ``--resume``) that continues it from there."""
    from hclm_jax.training import checkpoints

    run_dir = _run_dir(args)
    unit = "step" if args.method in BC_METHODS else "epoch"
    seeds = getattr(args, "seed_list", None) or ()
    # A several-seed HRL run keeps each seed's checkpoints in RUN_DIR/seed_S (hrl_seeds).
    roots = ([run_dir / f"seed_{s}" / "checkpoints" for s in seeds]
             if args.method in HRL_METHODS and len(seeds) > 1 else [run_dir / "checkpoints"])
    try:
        steps = [checkpoints.CheckpointManager(r, None).latest_step() for r in roots]
        latest = None if None in steps else min(steps)
    except checkpoints.CheckpointError:
        latest = None
    of = f"every seed of {run_dir}" if len(roots) > 1 else str(run_dir)
    where = (f"the last complete checkpoint of {of} is {unit} {latest}" if latest is not None
             else f"{run_dir} holds no complete checkpoint yet (a resumed run starts over)")
    command = shlex.join(["python", "-m", "experiments.train", *argv]
                         + ([] if "--resume" in argv else ["--resume"]))
    return f"stopped by {signal_name}: {where}; continue with: {command}"


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    from hclm_jax import runtime, sharding

    try:  # several processes (JAX_COORDINATOR_ADDRESS etc.): before any other JAX work
        sharding.maybe_initialize_distributed()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    runtime.enable_compilation_cache()
    from hclm_jax.training import checkpoints, demos, interrupts

    try:
        with interrupts.stop_on_signals():
            return RUNNERS[args.method](args)
    except interrupts.Stopped as e:
        print(stopped_message(args, argv, e.signal_name), file=sys.stderr)
        return 128 + e.signum
    except (checkpoints.CheckpointError, demos.DatasetError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
