"""Random primitives on every task, checked for simulator defects (issue 15).

    python -m experiments.fuzz [--tasks a,b] [--primitives 500] [--batch-size 8] [--seed 0]
        [--ray-every 10] [--out FILE.jsonl] [--set KEY=VALUE ...] [--list-settings]

Per task: ``--primitives`` random primitives in batches of ``--batch-size`` worlds (pushes and
pick&places from uniformly random pixels with random angle bins; one action in eight is out of
range, to exercise the env's clipping), worlds reset as their episodes end. Counted, per task:

- ``nonfinite``: worlds whose qpos, qvel or heightmap hold a NaN or an infinity after a step;
- ``physics_failed``: the env's own flag (non-finite, exploded or too fast, ``Env.step``);
- ``fell_through``: objects in play below ``FELL_Z`` (the table top is z = 0);
- ``left_workspace``: objects in play more than ``LEFT_MARGIN`` outside the workspace's x/y
  bounds (objects not in play wait at their parking positions and are ignored);
- ``penetration``: worlds whose deepest contact is deeper than ``--max-penetration``;
- ``still_held``: worlds still holding an object by suction after a primitive ended;
- ``heightmap_mismatch``: sampled states (world 0, every ``--ray-every`` batched steps) where
  more than ``RAY_PIXEL_SHARE`` of the pixels differ from a ``mjx.ray`` reference
  (``heightmap.render_with_mjx_ray``) by more than ``RAY_TOLERANCE``;
- ``clipped``: out-of-range actions the env clipped (expected: about one in eight; not a failure).

Prints one line per task and writes JSON lines to ``--out``; exits 1 if any failure count is
non-zero, 2 on bad arguments.

``--set`` changes every task's env, dotted: ``task.*`` (each task's config; a key must suit
every task given), ``env.*`` (``EnvConfig``), ``scene.*`` (``SceneConfig``); ``--list-settings``
prints the keys valid for every task given.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard, before JAX starts)
from experiments import cli_types
from experiments.cli_types import positive_int

FELL_Z = -0.02  # m: an object centre this far below the table top fell through it
LEFT_MARGIN = 0.10  # m beyond the workspace bounds (pushes may nudge objects over the edge)
RAY_TOLERANCE = 0.005  # m
RAY_PIXEL_SHARE = 0.02
FAILURES = ("nonfinite", "physics_failed", "fell_through", "left_workspace", "penetration",
            "still_held", "heightmap_mismatch")


def random_actions(key, batch: int, out_of_range_share: float = 0.125):
    """[B] random actions: primitive 50/50, p0 and p1 uniform over the image, a random bin; a
    share of them with p0 pushed outside the image."""
    import jax
    import jax.numpy as jnp

    from hclm_jax import workspace as ws
    from hclm_jax.env import env as E

    k1, k2, k3, k4, k5, k6 = jax.random.split(key, 6)
    prim = jax.random.randint(k1, (batch,), 0, 2).astype(jnp.int32)
    hw = jnp.array([ws.HEIGHT, ws.WIDTH])
    p0 = jax.random.randint(k2, (batch, 2), 0, hw).astype(jnp.int32)
    p1 = jax.random.randint(k3, (batch, 2), 0, hw).astype(jnp.int32)
    n_bins = jnp.where(prim == E.PUSH, ws.PUSH_ROTATIONS, ws.PLACE_ROTATIONS)
    rot = (jax.random.uniform(k4, (batch,)) * n_bins).astype(jnp.int32)
    bad = jax.random.uniform(k5, (batch,)) < out_of_range_share
    off = jax.random.randint(k6, (batch, 2), 1, 50).astype(jnp.int32)
    p0 = jnp.where(bad[:, None], jnp.where(off % 2 == 0, -off, hw + off), p0)
    return E.Action(primitive=prim, p0=p0, p1=p1, rot=rot)


def _checks(env, max_penetration: float):
    """A jitted [B] state -> dict of [B] counts / flags (see the module docstring)."""
    import jax
    import jax.numpy as jnp

    from hclm_jax import workspace as ws
    from hclm_jax.env import suction

    ids = env.scene.ids
    body = jnp.asarray(ids.body)
    park = jnp.asarray(ids.park_pos)

    def one(state):
        d = state.pstate.data
        pos = d.xpos[body]  # [N, 3]
        in_play = jnp.linalg.norm(pos - park, axis=-1) > 0.05
        x, y = pos[:, 0], pos[:, 1]
        outside = ((x < ws.X_BOUNDS[0] - LEFT_MARGIN) | (x > ws.X_BOUNDS[1] + LEFT_MARGIN)
                   | (y < ws.Y_BOUNDS[0] - LEFT_MARGIN) | (y > ws.Y_BOUNDS[1] + LEFT_MARGIN))
        finite = (jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
                  & jnp.all(jnp.isfinite(state.obs.height)))
        contact = d._impl.contact
        depth = jnp.maximum(-jnp.min(contact.dist, initial=jnp.inf), 0.0)  # 0 with no contact
        return {"nonfinite": ~finite, "physics_failed": state.info["physics_failed"],
                "fell_through": jnp.sum(in_play & (pos[:, 2] < FELL_Z)),
                "left_workspace": jnp.sum(in_play & outside),
                "penetration": depth > max_penetration, "max_depth": depth,
                "still_held": suction.held_object(ids, state.pstate) >= 0,
                "clipped": state.info["action_clipped"]}

    return jax.jit(jax.vmap(one))


def _ray_mismatch(env, state) -> float:
    """Share of world 0's pixels off the mjx.ray reference by more than RAY_TOLERANCE."""
    import jax
    import numpy as np

    from hclm_jax.env import heightmap

    first = jax.tree.map(lambda x: x[0], state)
    ref = heightmap.render_with_mjx_ray(env.model_for(first), first.pstate.data)
    diff = np.abs(np.asarray(ref.height) - np.asarray(first.obs.height))
    return float((diff > RAY_TOLERANCE).mean())


def fuzz_task(name: str, primitives: int, batch: int, seed: int = 0, ray_every: int = 10,
              max_penetration: float = 0.01, roots: dict | None = None) -> dict:
    """Counts of one task (module docstring).

    ``roots``: the env's ``{"task", "env", "scene"}`` configs (``cli_types.env_roots`` with
    ``--set`` applied); None: the defaults.
    """
    import jax
    import numpy as np

    from hclm_jax.env import env as E
    from hclm_jax.env import tasks
    from hclm_jax.training import rollout

    if roots is None:
        env = E.Env(tasks.make(name))
    else:
        env = E.Env(tasks.make(name, roots["task"]), roots["env"], roots["scene"])
    benv = E.BatchedEnv(env)
    checks = _checks(env, max_penetration)
    key = jax.random.PRNGKey(seed)
    key, k = jax.random.split(key)
    state = benv.reset(jax.random.split(k, batch))
    fresh = jax.jit(rollout.select_worlds)  # per world: the new episode where the old one ended
    counts = {k: 0 for k in FAILURES + ("clipped", "episodes_ended")}
    worst_depth, ray_share, n_steps, t0 = 0.0, [], 0, time.perf_counter()
    while n_steps * batch < primitives:
        key, ka, kr = jax.random.split(key, 3)
        state = benv.step(state, random_actions(ka, batch), check=False)
        c = jax.tree.map(np.asarray, checks(state))
        for k in FAILURES[:-1] + ("clipped",):
            counts[k] += int(np.sum(c[k]))
        worst_depth = max(worst_depth, float(np.max(c["max_depth"])))
        if ray_every and n_steps % ray_every == 0:
            share = _ray_mismatch(env, state)
            ray_share.append(share)
            counts["heightmap_mismatch"] += int(share > RAY_PIXEL_SHARE)
        done = np.asarray(state.done)
        counts["episodes_ended"] += int(done.sum())
        if done.any():
            state = fresh(jax.numpy.asarray(done), benv.reset(jax.random.split(kr, batch)), state)
        n_steps += 1
    return {"what": "fuzz", "task": name, "primitives": n_steps * batch, "batch": batch,
            "seed": seed, **counts, "max_penetration_m": worst_depth,
            "ray_checks": len(ray_share), "ray_worst_share": max(ray_share, default=0.0),
            "wall_s": time.perf_counter() - t0,
            "failed": any(counts[k] for k in FAILURES)}


def main(argv=None) -> int:
    from hclm_jax import runtime
    from hclm_jax.env import tasks

    p = argparse.ArgumentParser(prog="python -m experiments.fuzz", description=__doc__.split("\n")[0])
    p.add_argument("--tasks", default=None, help="comma-separated task names (default: all twelve)")
    p.add_argument("--primitives", type=positive_int, default=500, help="primitives per task")
    p.add_argument("--batch-size", type=positive_int, default=8, help="worlds stepped at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ray-every", type=int, default=10,
                   help="compare world 0's heightmap with mjx.ray every N batched steps (0: never)")
    p.add_argument("--max-penetration", type=float, default=0.01, help="m (default 0.01)")
    p.add_argument("--out", default=None, help="append JSON lines here")
    cli_types.add_settings_arguments(p)
    args = p.parse_args(argv)
    names = tasks.names() if args.tasks is None else [t for t in args.tasks.split(",") if t]
    bad = [t for t in names if t not in tasks.names()]
    if bad or not names:
        p.error(f"unknown task(s) {', '.join(bad) or '(none given)'}; valid tasks: "
                f"{', '.join(tasks.names())}")
    if args.ray_every < 0 or args.max_penetration <= 0:
        p.error("--ray-every must be >= 0 and --max-penetration > 0")
    all_roots = cli_types.check_env_settings(p, args, names)
    runtime.enable_compilation_cache()
    print(f"device: {runtime.device_description()}")
    any_failed = False
    for name, roots in zip(names, all_roots):
        row = fuzz_task(name, args.primitives, args.batch_size, args.seed, args.ray_every,
                        args.max_penetration, roots if args.settings else None)
        if args.settings:
            row["settings"] = list(args.settings)
        any_failed |= row["failed"]
        print(f"{name:<32} " + " ".join(f"{k}={row[k]}" for k in FAILURES + ("clipped",))
              + f" max_depth={row['max_penetration_m'] * 1000:.1f}mm "
                f"ray_worst={row['ray_worst_share']:.3f} ({row['wall_s']:.0f} s)", flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
    return 1 if any_failed else 0


if __name__ == "__main__":
    sys.exit(main())
