"""Evaluate a saved pick/place policy (issue 4; DESIGN section 8).

    python -m experiments.evaluate --task block-insertion --checkpoint DIR [--episodes N]
        [--step best|latest|K] [--split test|validation] [--batch-size B] [--out FILE]
        [--policy option|pp-random-push]

DIR is a run directory, its ``checkpoints/`` directory or one ``step_*`` directory. Runs N
greedy episodes (default 100) on the test seeds, prints the success rate and mean episode length
and writes them as JSON to FILE (default DIR/evaluate-TASK-SPLIT-N.json; never overwritten).
A missing or corrupt checkpoint exits 1 with a message; bad arguments exit 2.

Baselines of the paper's Table II from a clean task's BC run: ``--task cluttered-X`` with the
default ``--policy option`` is Pick&Place-only; ``--policy pp-random-push`` alternates that
option with random pushes (Pick&Place+Random push, ``hclm_jax.training.baselines``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard, before JAX starts)
from experiments.cli_types import non_negative_int, positive_int



def parse_args(argv=None) -> argparse.Namespace:
    from hclm_jax.env import tasks

    p = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--task", required=True, help="task name: " + ", ".join(tasks.names()))
    p.add_argument("--checkpoint", required=True, help="run, checkpoints or step directory")
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--step", default="best", help="best (default), latest or a step number")
    p.add_argument("--split", default="test", choices=("test", "validation"))
    p.add_argument("--batch-size", type=positive_int, default=50, help="episodes run at once")
    p.add_argument("--out", default=None, help="JSON file to write")
    p.add_argument("--policy", default="option", choices=("option", "pp-random-push"),
                   help="option: the saved pick&place policy alone (default); pp-random-push: "
                        "it alternated with random pushes (paper's Pick&Place+Random push)")
    p.add_argument("--progress", action="store_true", help="progress bar over episodes")
    args = p.parse_args(argv)
    if args.task not in tasks.names():
        p.error(f"unknown task {args.task!r}; valid tasks: {', '.join(tasks.names())}")
    if args.step not in ("best", "latest"):
        try:
            args.step = int(args.step)
        except ValueError:
            p.error(f"--step must be best, latest or an integer, got {args.step!r}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from hclm_jax import runtime

    runtime.enable_compilation_cache()
    from hclm_jax.training import bc_train, checkpoints, seeds

    try:
        agent, config, step = bc_train.load_agent(args.checkpoint, args.step)
    except checkpoints.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    split_seeds = (seeds.test_seeds if args.split == "test" else seeds.validation_seeds)(args.episodes)
    t0 = time.perf_counter()
    batch = min(args.batch_size, args.episodes)
    if args.policy == "option":
        evaluate = bc_train.make_env_evaluator(args.task, batch, args.progress)
        out = evaluate(agent, split_seeds)
    else:
        from hclm_jax.env import tasks
        from hclm_jax.env.env import Env
        from hclm_jax.training import baselines, rollout

        policy = baselines.alternating_policy(bc_train.params_policy(agent.config))
        res = rollout.run_episodes(Env(tasks.make(args.task)), policy, split_seeds, batch,
                                   progress_bar=args.progress, params=agent.variables)
        out = bc_train.summarize_episodes(res.success, res.length,
                                          {"env_steps_per_s": res.env_steps / max(res.wall_s, 1e-9)})
    result = {"task": args.task, "trained_on": config.task, "method": config.method,
              "policy": args.policy,
              "checkpoint": str(args.checkpoint), "step": step, "split": args.split,
              **out, "device": runtime.device_description(), "wall_time_s": time.perf_counter() - t0}
    print(f"{args.task} ({args.split}, {out['episodes']} episodes, step {step}): "
          f"success rate {out['success_rate']:.3f}, mean episode length {out['mean_length']:.2f}")
    path = Path(args.out) if args.out else (
        checkpoints.checkpoint_root(args.checkpoint).parent
        / f"evaluate-{args.task}-{args.split}-{args.episodes}"
          f"{'' if args.policy == 'option' else '-' + args.policy}.json")
    if path.exists():
        path = path.with_name(f"{path.stem}-{int(time.time())}{path.suffix}")
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
