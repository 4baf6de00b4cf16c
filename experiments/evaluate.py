"""Evaluate a saved pick/place policy or HCLM run (issues 4 and 5; DESIGN sections 8, 9).

    python -m experiments.evaluate --task block-insertion --checkpoint DIR [--episodes N]
        [--step best|latest|K] [--split test|validation] [--batch-size B] [--out FILE]
        [--policy option|pp-random-push|pp-object-push] [--n-additional K]
        [--set KEY=VALUE ...] [--list-settings]

DIR is a run directory, its ``checkpoints/`` directory or one ``step_*`` directory. Runs N
greedy episodes (default 100) on the test seeds, prints the success rate and mean episode length
and writes them as JSON to FILE (default DIR/evaluate-TASK-SPLIT-N.json; never overwritten).
A missing or corrupt checkpoint exits 1 with a one-line message; bad arguments, and a run that
is neither a BC option, an HCLM run nor a RoManNet run, exit 2.

A BC run (``python -m experiments.train --method transporter|two-stream|romannet-bc``; the last:
RoManNet-demo's pick and place GR-ConvNets, ``hclm_jax.training.romannet_bc_train``) is a greedy
pick&place policy; the JSON names its method, preset and whether CLIP weights were used (never
for the Transporter and romannet-bc). A several-seed BC run (``--seeds``) is evaluated seed by
seed, each at its own best step by default (or all at ``--step``), on the same episodes: the JSON
holds the mean over seeds under the one-seed names, ``success_rate_std`` and
``mean_length_std`` (ddof 0), ``seeds``, ``per_seed`` (each seed's rate, length and step) and
``step`` as the list of the seeds' steps.

Baselines of the paper's Table II from a clean task's BC run: ``--task cluttered-X`` with the
default ``--policy option`` is Pick&Place-only; ``--policy pp-random-push`` alternates that
option with pushes from uniformly random pixels and directions (Pick&Place+Random push,
``hclm_jax.training.baselines``); ``--policy pp-object-push`` starts those pushes on object
pixels only (this project's variant before session 6). The paper's baselines use the two-stream
option; with a romannet-bc run they are RoManNet-demo's nets under the same policy (ours).

An HCLM run directory (``python -m experiments.train --task cluttered-X``) is evaluated with its
own pick&place option (a several-seed run, ``--seeds``: each ``seed_S`` on the same episodes,
the JSON as for BC seeds, with ``epoch`` the seeds' epochs); ``--n-additional K`` changes the number of grey cubes (6..16) for the
generalization test of the paper's Table III (trained with 6). A RoManNet run (``--method
romannet``: push, pick and place by RL, ``hclm_jax.training.romannet_train.evaluate_run``) is
evaluated the same way, ``--batch-size`` worlds at once (greedy: the result does not depend on
it).

``--set`` changes the evaluation env, dotted: ``task.*`` (the task's config, after
``--n-additional``: ``--n-additional 8`` is ``--set task.clutter.n_additional=8``), ``env.*``
(``EnvConfig``) and ``scene.*`` (``SceneConfig``); ``--list-settings`` prints every key. An HCLM
run keeps its own env and scene settings and takes ``task.*`` only, on top of the task settings
it was trained with (``experiments.train --set task.*``, e.g. the pile layout): a run trained on
the pile is evaluated on the pile. The settings are recorded in the JSON.

Imports of the package are deferred into the functions that need them, so that ``--help`` and
argument errors do not wait for the networks and the training code; the one package module
they load is ``hclm_jax.env.tasks`` for the task list (it starts MuJoCo-MJX and JAX).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard, before JAX starts)
from experiments import cli_types
from experiments.cli_types import positive_int
from hclm_jax import overrides



BC_BATCH = 50  # --batch-size's default for a BC option


def parse_args(argv=None) -> argparse.Namespace:
    from hclm_jax.env import tasks

    p = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--task", required=True, help="task name: " + ", ".join(tasks.names()))
    p.add_argument("--checkpoint", required=True, help="run, checkpoints or step directory")
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--step", default="best", help="best (default), latest or a step number")
    p.add_argument("--split", default="test", choices=("test", "validation"))
    p.add_argument("--batch-size", type=positive_int, default=None,
                   help="episodes run at once (default: 50 for a BC option, the run's num_envs "
                        "for an HCLM or RoManNet run)")
    p.add_argument("--out", default=None, help="JSON file to write")
    p.add_argument("--policy", default="option",
                   choices=("option", "pp-random-push", "pp-object-push"),
                   help="option: the saved pick&place policy alone (default); pp-random-push: "
                        "it alternated with pushes from uniformly random pixels and directions "
                        "(paper's Pick&Place+Random push); pp-object-push: the same with pushes "
                        "starting on object pixels only")
    p.add_argument("--n-additional", type=positive_int, default=None,
                   help="grey cubes in a cluttered task (6..16; default: the task's 6)")
    p.add_argument("--progress", action="store_true", help="progress bar over episodes")
    cli_types.add_settings_arguments(p)
    args = p.parse_args(argv)
    if args.task not in tasks.names():
        p.error(f"unknown task {args.task!r}; valid tasks: {', '.join(tasks.names())}")
    if args.n_additional is not None:
        from hclm_jax.env.tasks.clutter import N_ADDITIONAL_RANGE

        low, high = N_ADDITIONAL_RANGE
        if not args.task.startswith(tasks.CLUTTERED_PREFIX):
            p.error(f"--n-additional applies to cluttered tasks only; {args.task!r} has no grey "
                    f"cubes (pass cluttered-{args.task} or leave --n-additional out)")
        if not low <= args.n_additional <= high:
            p.error(f"--n-additional must be {low}..{high} grey cubes (the paper's range), got "
                    f"{args.n_additional}")
    if args.step not in ("best", "latest"):
        try:
            args.step = int(args.step)
        except ValueError:
            p.error(f"--step must be best, latest or an integer, got {args.step!r}")
    cli_types.check_env_settings(p, args, [args.task])
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from hclm_jax import runtime

    runtime.enable_compilation_cache()
    from hclm_jax.training import (bc_train, checkpoints, hrl_train, presets, romannet_bc_train,
                                   seeds)

    from hclm_jax.training import hrl_seeds

    if hrl_train.is_hclm_checkpoint(args.checkpoint) or hrl_seeds.seed_run_dirs(args.checkpoint):
        return _evaluate_hclm(args)
    from hclm_jax.training import romannet_train

    if romannet_train.is_romannet_checkpoint(args.checkpoint):
        return _evaluate_hclm(args, romannet=True)
    try:  # a BC run of any method: transporter, two-stream or romannet-bc; every seed of it
        loaded, config = romannet_bc_train.load_bc_agents(args.checkpoint, args.step)
    except checkpoints.CheckpointError as e:
        _error(e)
        return 1
    except ValueError as e:  # a run of a method that is not a pick&place option
        _error(f"{e}; evaluate takes those and HCLM runs")
        return 2
    split_seeds = (seeds.test_seeds if args.split == "test" else seeds.validation_seeds)(args.episodes)
    t0 = time.perf_counter()
    evaluate = _bc_evaluator(args, min(args.batch_size or BC_BATCH, args.episodes))
    outs = [evaluate(agent, split_seeds) for _, agent, _ in loaded]
    out, step = outs[0], loaded[0][2]
    per_seed = {}
    if len(loaded) > 1:  # a several-seed run: the mean under the one-seed names, each seed beside
        per_seed = bc_train.seed_results([s for s, _, _ in loaded], outs,
                                         steps=[st for _, _, st in loaded])
        out = {**out, "success_rate": per_seed["test_success_rate_mean"],
               "mean_length": per_seed["test_mean_episode_length_mean"],
               "success_rate_std": per_seed["test_success_rate_std"],
               "mean_length_std": per_seed["test_mean_episode_length_std"]}
        step = [st for _, _, st in loaded]
        per_seed = {"seeds": per_seed["seeds"], "per_seed": per_seed["per_seed"]}
    result = {"task": args.task, "trained_on": config.task, "method": config.method,
              "preset": config.preset, "scale": presets.scale_of(config.preset),
              "pick_place_option_kind": "bc",
              "clip_weights_used": bool(config.method == "two-stream"
                                        and config.network.two_stream.use_clip),
              "policy": args.policy, "n_additional": args.n_additional,
              "checkpoint": str(args.checkpoint), "step": step, "split": args.split,
              **_settings_record(args), **out, **per_seed,
              "device": runtime.device_description(), "wall_time_s": time.perf_counter() - t0}
    for (s, _, st), o in zip(loaded, outs) if per_seed else ():
        print(f"  seed {s} (step {st}): success rate {o['success_rate']:.3f}, mean episode "
              f"length {o['mean_length']:.2f}")
    spread = (f" ± {out['success_rate_std']:.3f} (mean ± std over seeds "
              f"{', '.join(str(s) for s, _, _ in loaded)})" if per_seed else "")
    print(f"{args.task} ({args.split}, {out['episodes']} episodes, step {step}): "
          f"success rate {out['success_rate']:.3f}{spread}, mean episode length "
          f"{out['mean_length']:.2f}")
    path = Path(args.out) if args.out else (
        checkpoints.checkpoint_root(args.checkpoint).parent
        / f"evaluate-{args.task}-{args.split}-{args.episodes}"
          f"{'' if args.policy == 'option' else '-' + args.policy}"
          f"{'' if args.n_additional is None else f'-clutter{args.n_additional}'}.json")
    _write(path, result)
    return 0


def _bc_evaluator(args, batch: int):
    """``evaluate(agent, seeds) -> {"success_rate", "mean_length", "episodes", ...}`` of one BC
    option under ``args``: the option alone on the task's own env, or (``--policy``,
    ``--n-additional``, ``--set``) a baseline policy around it on the env those settings give."""
    from hclm_jax.training import bc_train

    if args.policy == "option" and args.n_additional is None and not args.settings:
        return bc_train.make_env_evaluator(args.task, batch, args.progress)
    from hclm_jax.env import tasks
    from hclm_jax.env.env import Env
    from hclm_jax.training import baselines, rollout

    roots = _roots(args)
    env = Env(tasks.make(args.task, roots["task"]), roots["env"], roots["scene"])

    def evaluate(agent, split_seeds):
        policy = agent.rollout_policy  # params_policy of its nets (Transporter or GR-ConvNet)
        if args.policy in ("pp-random-push", "pp-object-push"):
            start = "uniform" if args.policy == "pp-random-push" else "objects"
            policy = baselines.alternating_policy(policy, push_start=start)
        res = rollout.run_episodes(env, policy, split_seeds, batch,
                                   progress_bar=args.progress, params=agent.variables)
        return bc_train.summarize_episodes(
            res.success, res.length, {"env_steps_per_s": res.env_steps / max(res.wall_s, 1e-9)})

    return evaluate


def _error(e) -> None:
    """``error: MESSAGE`` on stderr as one line (an orbax error inside ``e`` may span several)."""
    print("error: " + " ".join(str(e).split()), file=sys.stderr)


def _roots(args) -> dict:
    """The evaluation env's roots (``cli_types.env_roots``): the task's config with
    ``--n-additional`` grey cubes if given, then ``--set`` (checked while parsing)."""
    from hclm_jax.env import tasks

    roots = {**cli_types.env_roots(args.task),
             "task": tasks.config_with_clutter(args.task, args.n_additional)}
    return overrides.apply(roots, args.settings)


def _settings_record(args) -> dict:
    """``{"settings": [...]}`` for the result JSON if ``--set`` was given, else {}."""
    return {"settings": list(args.settings)} if args.settings else {}


def _write(path: Path, result: dict) -> None:
    """Write ``result`` as JSON to ``path`` (a new name if it exists: nothing is overwritten)."""
    if path.exists():
        path = path.with_name(f"{path.stem}-{int(time.time())}{path.suffix}")
    from hclm_jax.training import checkpoints

    checkpoints.write_json(path, result)
    print(f"wrote {path}")


def _evaluate_hclm(args, romannet: bool = False) -> int:
    """An HCLM run (one or several seeds), or with ``romannet`` a ``--method romannet`` run
    (``romannet_train.evaluate_run``, ``--batch-size`` worlds at once), on its own task
    settings plus ``--n-additional`` and ``--set task.*``."""
    from hclm_jax import runtime
    from hclm_jax.training import checkpoints, hrl_seeds, hrl_train, romannet_train

    kind = "a RoManNet run has no option" if romannet else "an HCLM run uses its own option"
    if args.policy != "option":
        print(f"error: --policy applies to BC checkpoints; {kind}", file=sys.stderr)
        return 2
    other = sorted(cli_types.settings_roots(args.settings) - {"task"})
    if other:
        run = "a RoManNet" if romannet else "an HCLM"
        print(f"error: --set {', '.join(r + '.*' for r in other)} applies to BC checkpoints; "
              f"{run} run keeps its own env and scene settings (task.* may be set)",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    several = not romannet and hrl_seeds.seed_run_dirs(args.checkpoint)  # each seed, then mean
    evaluate = hrl_seeds.evaluate_seeds if several else hrl_train.evaluate_run
    if romannet:
        evaluate = romannet_train.evaluate_run
    try:  # the run's own task settings, then --n-additional, then --set task.*
        out = evaluate(args.checkpoint, args.task, args.episodes, args.step, args.split,
                       args.n_additional, task_settings=args.settings,
                       batch_size=args.batch_size)
    except checkpoints.CheckpointError as e:
        _error(e)
        return 1
    except ValueError as e:
        _error(e)
        return 2
    result = {"checkpoint": str(args.checkpoint), "split": args.split, **out,
              **_settings_record(args),
              "device": runtime.device_description(), "wall_time_s": time.perf_counter() - t0}
    spread = (f" ± {out['success_rate_std']:.3f} (mean ± std over seeds "
              f"{', '.join(map(str, out['seeds']))})" if several else "")
    print(f"{args.task} ({args.split}, {out['episodes']} episodes, epoch {out['epoch']}, "
          f"{out['n_additional']} grey cubes): success rate {out['success_rate']:.3f}{spread}, "
          f"mean episode length {out['mean_episode_length']:.2f}")
    run_dir = (Path(args.checkpoint) if several
               else checkpoints.checkpoint_root(args.checkpoint).parent)
    name = f"evaluate-{args.task}-{args.split}-{args.episodes}-clutter{out['n_additional']}.json"
    path = Path(args.out) if args.out else run_dir / name
    _write(path, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
