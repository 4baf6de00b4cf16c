"""Benchmarks (DESIGN section 10). Speed targets are checked here, never in tests.

    python -m experiments.bench --what env [--batch-sizes 1,16,256] [--blocks 12] [--iters 5]

``--what env``: primitives/s (one primitive = push or pick&place, settling and the heightmap of
the result included) and heightmaps/s against batch size, physics steps and simulated seconds
per primitive, compile times and peak memory, on whatever device JAX uses (printed). Actions are
random: half pushes, half pick&places, each starting on a random visible object pixel. Results
are printed as a table and appended as JSON lines to ``--out`` if given.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard, before JAX starts)
from hclm_jax import runtime


def _peak_memory_bytes() -> int:
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        return int(stats["peak_bytes_in_use"])
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # CPU: process RSS


def random_actions(key, obs):
    """Random actions [B]: primitive 50/50, p0 on a random object pixel, p1 anywhere, random bin."""
    import jax
    import jax.numpy as jnp

    from hclm_jax import workspace as ws
    from hclm_jax.env import env as E

    def one(k, seg):
        k1, k2, k3, k4 = jax.random.split(k, 4)
        prim = jax.random.randint(k1, (), 0, 2)
        mask = (seg >= 0).reshape(-1)
        logits = jnp.where(mask, 0.0, -1e9)
        flat = jax.random.categorical(k2, jnp.where(mask.any(), logits, 0.0))
        p0 = jnp.stack([flat // ws.WIDTH, flat % ws.WIDTH]).astype(jnp.int32)
        p1 = jax.random.randint(k3, (2,), jnp.array([20, 20]), jnp.array([ws.HEIGHT - 20, ws.WIDTH - 20]))
        n_bins = jnp.where(prim == E.PUSH, ws.PUSH_ROTATIONS, ws.PLACE_ROTATIONS)
        rot = jax.random.randint(k4, (), 0, n_bins)
        return E.Action(primitive=prim.astype(jnp.int32), p0=p0, p1=p1, rot=rot.astype(jnp.int32))

    keys = jax.random.split(key, obs.segmentation.shape[0])
    return jax.vmap(one)(keys, obs.segmentation)


def bench_env(batch_sizes, n_blocks: int, iters: int, out, timestep: float | None = None):
    import jax
    import numpy as np

    from hclm_jax.env import env as E
    from hclm_jax.env import heightmap
    from hclm_jax.env.scene import SceneConfig
    from hclm_jax.env.task import BlocksTask

    scene_config = SceneConfig() if timestep is None else SceneConfig(
        timestep=timestep, contact_solref=max(SceneConfig.contact_solref, 2 * timestep))
    env = E.Env(BlocksTask(n_blocks=n_blocks), scene_config=scene_config)
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    acts = jax.jit(random_actions)
    render = jax.jit(jax.vmap(lambda st: env.observe(st.pstate, st.fields)))
    dt = env.scene.config.timestep
    device = runtime.device_description()
    print(f"device: {device}")
    print(f"scene: {n_blocks} loose 4 cm blocks, timestep {dt} s, "
          f"{env.scene.mj_model.nv} dofs, max_geom_pairs/contact points "
          f"{[float(env.scene.mj_model.numeric_data[i]) for i in range(env.scene.mj_model.nnumeric)]}")
    header = f"{'B':>6} {'prim/s':>10} {'hmaps/s':>10} {'steps/prim':>10} {'sim s/prim':>10} " \
             f"{'compile s':>10} {'peak MB':>9}"
    print(header)
    rows = []
    for b in batch_sizes:
        try:
            key = jax.random.PRNGKey(0)
            keys = jax.random.split(key, b)
            t0 = time.perf_counter()
            state = jax.block_until_ready(reset(keys))
            t_reset = time.perf_counter() - t0
            a = acts(jax.random.PRNGKey(1), state.obs)
            t0 = time.perf_counter()
            state = jax.block_until_ready(step(state, a))
            t_step = time.perf_counter() - t0
            jax.block_until_ready(render(state))
            # Timed: iters steps, each with fresh random actions (action sampling included).
            n_phys = []
            t0 = time.perf_counter()
            for i in range(iters):
                a = acts(jax.random.PRNGKey(10 + i), state.obs)
                state = step(state, a)
                n_phys.append(state.info["physics_steps"])
            jax.block_until_ready(state)
            t_steps = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(iters):
                hm = render(state)
            jax.block_until_ready(hm)
            t_render = time.perf_counter() - t0
            phys = float(np.mean(np.asarray(n_phys)))
            failed = int(np.asarray(state.info["physics_failed"]).sum())
            row = {
                "what": "env", "device": device, "batch": b, "blocks": n_blocks,
                "primitives_per_s": b * iters / t_steps, "heightmaps_per_s": b * iters / t_render,
                "physics_steps_per_primitive": phys, "sim_seconds_per_primitive": phys * dt,
                "compile_reset_s": t_reset, "compile_step_s": t_step,
                "peak_memory_mb": _peak_memory_bytes() / 2**20, "iters": iters,
                "physics_failed_envs": failed, "timestep": dt,
            }
        except Exception as e:  # noqa: BLE001  (report OOM and go on with the next size)
            msg = str(e).splitlines()[0][:200]
            print(f"{b:>6} failed: {msg}")
            rows.append({"what": "env", "device": device, "batch": b, "error": msg})
            continue
        rows.append(row)
        print(f"{b:>6} {row['primitives_per_s']:>10.1f} {row['heightmaps_per_s']:>10.1f} "
              f"{phys:>10.1f} {phys * dt:>10.2f} {t_reset + t_step:>10.1f} {row['peak_memory_mb']:>9.0f}")
        sys.stdout.flush()
        if out:
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--what", choices=["env"], default="env", help="what to benchmark")
    p.add_argument("--batch-sizes", default="1,16,256,1024,4096",
                   help="comma-separated batch sizes (default: 1,16,256,1024,4096)")
    p.add_argument("--blocks", type=int, default=12, help="loose 4 cm blocks in the scene (default 12)")
    p.add_argument("--iters", type=int, default=5, help="timed steps per batch size (default 5)")
    p.add_argument("--out", default=None, help="append JSON lines here")
    p.add_argument("--timestep", type=float, default=None,
                   help="physics timestep in s (default: SceneConfig's 0.005; contact solref >= 2 dt)")
    args = p.parse_args(argv)
    try:
        sizes = [int(s) for s in args.batch_sizes.split(",") if s.strip()]
    except ValueError:
        p.error(f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}")
    if not sizes or min(sizes) < 1:
        p.error("--batch-sizes must list positive integers")
    if args.blocks < 1 or args.iters < 1:
        p.error("--blocks and --iters must be >= 1")
    runtime.enable_compilation_cache()
    if args.timestep is not None and not 0 < args.timestep <= 0.01:
        p.error("--timestep must be in (0, 0.01] (the servos are unstable beyond 0.01 s)")
    bench_env(sizes, args.blocks, args.iters, args.out, args.timestep)


if __name__ == "__main__":
    main()
