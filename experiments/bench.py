"""Benchmarks (DESIGN section 10). Speed targets are checked here, never in tests.

    python -m experiments.bench --what env [--batch-sizes 1,16,256] [--blocks 12] [--iters 5]
    python -m experiments.bench --what oracle [--tasks block-insertion,...] [--episodes 100]
        [--batch-size 100]
    python -m experiments.bench --what devices [--devices 1,2,4] [--batch-sizes 4] [--blocks 12]
    python -m experiments.bench --what train [--presets cpu,default] [--algorithms
        bc-transporter,bc-two-stream,hclm] [--online-rotations touched,all] [--iters 3]
        [--tasks cluttered | --reproject FILE [--tasks ...]]
    ... --what env|oracle [--set KEY=VALUE ...] [--list-settings]

``--what env``: primitives/s (one primitive = push or pick&place, settling and the heightmap of
the result included) and heightmaps/s against batch size, physics steps and simulated seconds
per primitive, the share of raw MJX stepping reached (physics steps/s of the primitive loop
over those of a bare ``mjx.step`` loop of the same worlds and batch, controls held), compile
times (all sizes compiled at once, in parallel threads, before any is
timed) and peak memory, on whatever device JAX uses (printed). Actions are
random: half pushes, half pick&places, each starting on a random visible object pixel. Results
are printed as a table and appended as JSON lines to ``--out`` if given.

``--what oracle``: each task's scripted oracle on ``--episodes`` test-seed episodes, run
``--batch-size`` at a time after one untimed warm-up batch on validation seeds (compilation):
success rate, mean episode length, episodes/s, demos/s (successful episodes/s) and env-steps/s,
compile time, and (JSON) ``batched_steps`` and ``world_use``, the share of stepped worlds that
ran an episode (ended worlds take the next episodes, so only the run's tail idles). Default tasks: all twelve (the cluttered ones are references: the oracle does not
push).

``--what devices``: primitives/s of the batched env and updates/s of the cpu preset's HCLM
update with the worlds and samples split over 1, 2, ... local devices (``--devices 1,2,4``;
fake CPU devices with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``).

``--what train``: FLOPs, memory, compile time and updates/s of one BC or HCLM update per preset,
and the projected H100 wall time of the preset's protocol (``experiments.bench_train``).

``--set`` (``--what env`` and ``oracle``) changes the benchmarked env, dotted: ``env.*``
(``EnvConfig``), ``scene.*`` (``SceneConfig``, after ``--timestep``) and, for ``--what oracle``,
``task.*`` (each task's config; a key must suit every task given); ``--list-settings`` prints
the keys. The settings are recorded in the JSON lines.

Imports of JAX and of the package are deferred into the functions that need them, so that ``--help``
and argument errors return instantly, before JAX loads.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import json
import resource
import sys
import time
from typing import Sequence

import hclm_jax  # noqa: F401  (XLA:CPU deadlock guard, before JAX starts)
from experiments import cli_types


def _runtime():
    """``hclm_jax.runtime``, imported on first use (it loads JAX)."""
    from hclm_jax import runtime

    return runtime


RAW_PHYSICS_STEPS = 100  # --what env: physics steps per timed run of raw MJX stepping


def _peak_memory_bytes() -> int:
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        return int(stats["peak_bytes_in_use"])
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # CPU: process RSS


def _settings_record(settings: Sequence[str]) -> dict:
    """``{"settings": [...]}`` for a JSON row if ``--set`` was given, else {}."""
    return {"settings": list(settings)} if settings else {}


def _record(out, row: dict) -> None:
    """Flush the printed table and append ``row`` as a JSON line to ``out`` (if given)."""
    sys.stdout.flush()
    if out:
        with open(out, "a") as f:
            f.write(json.dumps(row) + "\n")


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


def _compile_all(batch_sizes, reset, step, acts, render, raw) -> dict:
    """{batch: {"reset", "step", "acts", "render", "raw": compiled executables, "compile_s"} or
    the exception}: every batch size compiled ahead of the timed runs, in parallel threads (XLA
    compiles outside the GIL), so that compile time does not add up over sizes."""
    import jax
    import jax.numpy as jnp

    key_s = jax.ShapeDtypeStruct((2,), jnp.uint32)

    def one(b):
        t0 = time.perf_counter()
        keys = jax.ShapeDtypeStruct((b, 2), jnp.uint32)
        st = jax.eval_shape(reset, keys)
        a = jax.eval_shape(acts, key_s, st.obs)
        out = {"reset": reset.lower(keys).compile(), "step": step.lower(st, a).compile(),
               "acts": acts.lower(key_s, st.obs).compile(), "render": render.lower(st).compile(),
               "raw": raw.lower(st).compile()}
        out["compile_s"] = time.perf_counter() - t0
        return out

    res = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=len(batch_sizes)) as pool:
        futures = {b: pool.submit(one, b) for b in batch_sizes}
        for b, f in futures.items():
            try:
                res[b] = f.result()
            except Exception as e:  # noqa: BLE001  (reported with that size's row)
                res[b] = e
    return res


def timestep_scene(timestep: float | None):
    """``SceneConfig()``, with ``timestep`` (s) and a contact solref of at least 2 timesteps if
    ``timestep`` is given (``--timestep``)."""
    from hclm_jax.env.scene import SceneConfig

    return SceneConfig() if timestep is None else SceneConfig(
        timestep=timestep, contact_solref=max(SceneConfig.contact_solref, 2 * timestep))


def bench_env(batch_sizes, n_blocks: int, iters: int, out, timestep: float | None = None,
              roots: dict | None = None, settings: Sequence[str] = ()):
    """Primitives/s and more of loose blocks against batch size (module docstring).

    ``roots``: ``{"env": EnvConfig, "scene": SceneConfig}`` built by ``--set`` (its scene
    replaces ``timestep``'s), None: the defaults; ``settings``: the ``--set`` strings, recorded
    in each row.
    """
    import jax
    import numpy as np

    from hclm_jax.env import env as E
    from hclm_jax.env import physics
    from hclm_jax.env.task import BlocksTask

    if roots is None:
        env = E.Env(BlocksTask(n_blocks=n_blocks), scene_config=timestep_scene(timestep))
    else:
        env = E.Env(BlocksTask(n_blocks=n_blocks), roots["env"], roots["scene"])
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    acts = jax.jit(random_actions)
    render = jax.jit(jax.vmap(lambda st: env.observe(st.pstate, st.fields)))
    # Raw MJX stepping of the same worlds: RAW_PHYSICS_STEPS steps with the controls held (no
    # IK, no primitive schedule, no settle test, no heightmap), the ceiling the primitive loop
    # is measured against ("share of raw MJX stepping", issue 12 item 4).
    raw = jax.jit(jax.vmap(lambda st: physics.step(env.model_for(st), st.pstate,
                                                   st.pstate.data.ctrl, RAW_PHYSICS_STEPS)))
    dt = env.scene.config.timestep
    device = _runtime().device_description()
    print(f"device: {device}")
    print(f"scene: {n_blocks} loose 4 cm blocks, timestep {dt} s, "
          f"{env.scene.mj_model.nv} dofs, max_geom_pairs/contact points "
          f"{[float(env.scene.mj_model.numeric_data[i]) for i in range(env.scene.mj_model.nnumeric)]}")
    compiled = _compile_all(batch_sizes, reset, step, acts, render, raw)
    header = f"{'B':>6} {'prim/s':>10} {'hmaps/s':>10} {'steps/prim':>10} {'sim s/prim':>10} " \
             f"{'raw share':>10} {'compile s':>10} {'peak MB':>9}"
    print(header)
    rows = []
    for b in batch_sizes:
        try:
            fns = compiled[b]
            if isinstance(fns, Exception):
                raise fns
            reset_b, step_b, acts_b, render_b = fns["reset"], fns["step"], fns["acts"], fns["render"]
            key = jax.random.PRNGKey(0)
            keys = jax.random.split(key, b)
            t0 = time.perf_counter()
            state = jax.block_until_ready(reset_b(keys))
            t_reset_run = time.perf_counter() - t0
            a = acts_b(jax.random.PRNGKey(1), state.obs)
            t0 = time.perf_counter()
            state = jax.block_until_ready(step_b(state, a))
            t_first_step = time.perf_counter() - t0
            jax.block_until_ready(render_b(state))
            # Timed: iters steps, each with fresh random actions (action sampling included).
            n_phys = []
            t0 = time.perf_counter()
            for i in range(iters):
                a = acts_b(jax.random.PRNGKey(10 + i), state.obs)
                state = step_b(state, a)
                n_phys.append(state.info["physics_steps"])
            jax.block_until_ready(state)
            t_steps = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(iters):
                hm = render_b(state)
            jax.block_until_ready(hm)
            t_render = time.perf_counter() - t0
            jax.block_until_ready(fns["raw"](state))  # warm-up run
            t0 = time.perf_counter()
            for _ in range(iters):
                ps = fns["raw"](state)
            jax.block_until_ready(ps)
            raw_steps_per_s = b * iters * RAW_PHYSICS_STEPS / (time.perf_counter() - t0)
            phys = float(np.mean(np.asarray(n_phys)))
            failed = int(np.asarray(state.info["physics_failed"]).sum())
            row = {
                "what": "env", "device": device, "batch": b, "blocks": n_blocks,
                "primitives_per_s": b * iters / t_steps, "heightmaps_per_s": b * iters / t_render,
                "physics_steps_per_primitive": phys, "sim_seconds_per_primitive": phys * dt,
                "raw_physics_steps_per_s": raw_steps_per_s,
                "raw_mjx_share": b * iters * phys / t_steps / raw_steps_per_s,
                "compile_s": fns["compile_s"], "reset_run_s": t_reset_run,
                "first_step_s": t_first_step,
                "peak_memory_mb": _peak_memory_bytes() / 2**20, "iters": iters,
                "physics_failed_envs": failed, "timestep": dt, **_settings_record(settings),
            }
        except Exception as e:  # noqa: BLE001  (report OOM and go on with the next size)
            msg = str(e).splitlines()[0][:200]
            print(f"{b:>6} failed: {msg}")
            rows.append({"what": "env", "device": device, "batch": b, "error": msg})
            _record(out, rows[-1])
            continue
        rows.append(row)
        print(f"{b:>6} {row['primitives_per_s']:>10.1f} {row['heightmaps_per_s']:>10.1f} "
              f"{phys:>10.1f} {phys * dt:>10.2f} {row['raw_mjx_share']:>10.2f} "
              f"{fns['compile_s']:>10.1f} {row['peak_memory_mb']:>9.0f}")
        _record(out, row)
    return rows


def bench_devices(counts, batch: int, n_blocks: int, iters: int, out, preset: str = "cpu"):
    """Primitives/s of the batched env and updates/s of the HCLM update (``preset``'s DLAN and
    replay batch) with the worlds and the update's samples split over 1, 2, ... local devices
    (``hclm_jax.sharding``, switched by ``HCLM_JAX_DEVICES`` in this process), issue 16 item 5.

    Fake CPU devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``) share the same
    cores, so on a CPU this measures the overhead of the split, not a speed-up.
    """
    import os

    import jax
    import jax.numpy as jnp

    from experiments import bench_train as bt
    from hclm_jax import sharding
    from hclm_jax.algorithms import hrl
    from hclm_jax.env import env as E
    from hclm_jax.env.task import BlocksTask
    from hclm_jax.training import hrl_train

    env = E.Env(BlocksTask(n_blocks=n_blocks))
    batched = E.BatchedEnv(env)
    acts = jax.jit(random_actions)
    config = hrl_train.preset_config(preset)
    tc = hrl_train.static_train_config(config)
    update_batch = bt._hrl_batch(tc, config.hrl.replay.batch_size)
    update = jax.jit(lambda st, b: hrl.update_step(st, sharding.constrain_worlds(b),
                                                   jnp.int32(0), tc))
    device = _runtime().device_description()
    print(f"device: {device}; {batch} worlds of {n_blocks} blocks; HCLM update of the {preset} "
          f"preset at batch {update_batch.r_t.shape[0]}")
    print(f"{'devices':>7} {'prim/s':>10} {'updates/s':>10} {'1st env s':>10} {'1st upd s':>10}")
    rows = []
    old = os.environ.get(sharding.DEVICES_ENV)
    try:
        for d in counts:
            os.environ[sharding.DEVICES_ENV] = str(d)
            keys = jax.random.split(jax.random.PRNGKey(0), batch)
            t0 = time.perf_counter()
            state = batched.reset(keys)
            state = jax.block_until_ready(
                batched.step(state, acts(jax.random.PRNGKey(1), state.obs), check=False))
            first_env = time.perf_counter() - t0
            t0 = time.perf_counter()
            for i in range(iters):
                state = batched.step(state, acts(jax.random.PRNGKey(10 + i), state.obs),
                                     check=False)
            jax.block_until_ready(state)
            env_s = time.perf_counter() - t0
            ts = sharding.replicate(hrl.init_train_state(jax.random.key(1), tc,
                                                         update_batch.obs_tm1[:1]))
            t0 = time.perf_counter()
            ts = jax.block_until_ready(update(ts, update_batch)[0])
            first_upd = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(iters):
                ts = update(ts, update_batch)[0]
            jax.block_until_ready(ts)
            upd_s = time.perf_counter() - t0
            row = {"what": "devices", "device": device, "devices": d, "batch": batch,
                   "blocks": n_blocks, "primitives_per_s": batch * iters / env_s,
                   "preset": preset, "update_batch": int(update_batch.r_t.shape[0]),
                   "updates_per_s": iters / upd_s, "update_s": upd_s / iters,
                   "first_env_step_s": first_env, "first_update_s": first_upd, "iters": iters,
                   "worlds_on_devices": len(state.obs.height.sharding.device_set)}
            rows.append(row)
            print(f"{d:>7} {row['primitives_per_s']:>10.2f} {row['updates_per_s']:>10.2f} "
                  f"{first_env:>10.1f} {first_upd:>10.1f}")
            _record(out, row)
    finally:
        if old is None:
            os.environ.pop(sharding.DEVICES_ENV, None)
        else:
            os.environ[sharding.DEVICES_ENV] = old
    return rows


def bench_oracle(task_names, episodes: int, batch_size: int, out, roots=None,
                 settings: Sequence[str] = ()):
    """Oracle success and speed per task (see the module docstring); returns the rows.

    ``roots``: per task, its ``{"task", "env", "scene"}`` configs built by ``--set``; None: the
    defaults. ``settings``: the ``--set`` strings, recorded in each row.
    """
    from hclm_jax.env import tasks
    from hclm_jax.env.env import Env
    from hclm_jax.training import rollout, seeds

    device = _runtime().device_description()
    print(f"device: {device}")
    print(f"{'task':<34} {'success':>8} {'mean len':>8} {'eps/s':>8} {'demos/s':>8} "
          f"{'steps/s':>8} {'compile s':>9}")
    rows = []
    b = min(batch_size, episodes)
    for i, name in enumerate(task_names):
        try:
            if roots is None:
                env = Env(tasks.make(name))
            else:
                env = Env(tasks.make(name, roots[i]["task"]), roots[i]["env"], roots[i]["scene"])
            t0 = time.perf_counter()
            rollout.run_oracle_episodes(env, seeds.validation_seeds(b), b)
            t_warm = time.perf_counter() - t0
            res = rollout.run_oracle_episodes(env, seeds.test_seeds(episodes), b)
        except Exception as e:  # noqa: BLE001  (report and go on with the next task)
            msg = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
            print(f"{name:<34} failed: {msg}")
            rows.append({"what": "oracle", "device": device, "task": name, "error": msg})
            _record(out, rows[-1])
            continue
        n_ok = int(res.success.sum())
        row = {"what": "oracle", "device": device, "task": name, "episodes": len(res.success),
               "batch": b, "success_rate": res.success_rate,
               "mean_episode_length": float(res.length.mean()),
               "ended_invalid": int(res.ended_invalid.sum()),
               "episodes_per_s": len(res.success) / res.wall_s, "demos_per_s": n_ok / res.wall_s,
               "env_steps_per_s": res.env_steps / res.wall_s, "wall_s": res.wall_s,
               "batched_steps": res.batched_steps,
               # share of the stepped worlds that ran an episode (per-world refill: idle worlds
               # only in the run's tail)
               "world_use": res.env_steps / max(res.batched_steps * b, 1),
               "warmup_s": t_warm, "max_steps": int(env.task.max_steps),
               **_settings_record(settings)}
        rows.append(row)
        print(f"{name:<34} {row['success_rate']:>8.2f} {row['mean_episode_length']:>8.2f} "
              f"{row['episodes_per_s']:>8.2f} {row['demos_per_s']:>8.2f} "
              f"{row['env_steps_per_s']:>8.1f} {t_warm:>9.1f}")
        _record(out, row)
    return rows


def _train_tasks(p, text, default_all: bool) -> list[str]:
    """``--tasks`` of ``--what train``: cluttered task names, or "cluttered" for all six; none
    given: all six with ``--reproject``, else none."""
    from hclm_jax.env import tasks

    cluttered = [t for t in tasks.names() if t.startswith(tasks.CLUTTERED_PREFIX)]
    if text is None:
        return cluttered if default_all else []
    names = cluttered if text == "cluttered" else [t for t in text.split(",") if t]
    bad = [t for t in names if t not in cluttered]
    if bad or not names:
        p.error(f"--tasks for --what train takes cluttered tasks ({', '.join(cluttered)}) or "
                f"'cluttered'; got {text!r}")
    return names


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--what", choices=["env", "oracle", "train", "devices"], default="env",
                   help="what to benchmark")
    p.add_argument("--devices", default=None,
                   help="--what devices: comma-separated device counts (default: 1 and all "
                        "local devices)")
    p.add_argument("--batch-sizes", default="1,16,256,1024,4096",
                   help="comma-separated batch sizes (default: 1,16,256,1024,4096)")
    p.add_argument("--blocks", type=int, default=12, help="loose 4 cm blocks in the scene (default 12)")
    p.add_argument("--iters", type=int, default=5,
                   help="timed steps per batch size, or (--what train) timed updates (default 5)")
    p.add_argument("--out", default=None, help="append JSON lines here")
    p.add_argument("--timestep", type=float, default=None,
                   help="physics timestep in s (default: SceneConfig's 0.005; contact solref >= 2 dt)")
    p.add_argument("--tasks", default=None,
                   help="--what oracle: comma-separated task names (default: all twelve); "
                        "--what train: also project each HCLM row's protocol per cluttered task "
                        "from its episode lengths (bench_train.task_lengths; 'cluttered': all "
                        "six) and each BC row's on the clean task of each "
                        "(bench_train.bc_task_lengths)")
    p.add_argument("--reproject", default=None, metavar="FILE",
                   help="--what train: print the per-task projections (--tasks, default all "
                        "six cluttered tasks) of the HCLM and BC rows of an earlier --what train "
                        "JSON-lines file, e.g. a GPU's measured rates; compiles nothing")
    p.add_argument("--episodes", type=int, default=100, help="--what oracle: test episodes per task")
    p.add_argument("--batch-size", type=int, default=100, help="--what oracle: episodes run at once")
    p.add_argument("--presets", default="cpu,default", help="--what train: presets (cpu,default)")
    p.add_argument("--algorithms", default="bc-transporter,bc-two-stream,hclm",
                   help="--what train: bc-transporter, bc-two-stream, hclm")
    p.add_argument("--online-rotations", default="touched,all",
                   help="--what train: HCLM update modes (HRLConfig.online_rotations)")
    p.add_argument("--push-maps", default="preset",
                   help="--what train: HCLM push-map modes (HRLConfig.push_maps: preset (each "
                        "preset's own: batch for every preset), "
                        "push-transitions, batch, needed)")
    p.add_argument("--correlations", default="preset",
                   help="--what train: BC transport correlations (TransporterConfig.correlation: "
                        "preset (the preset's own: fft, conv for small), conv, fft)")
    p.add_argument("--push-share", type=float, default=None,
                   help="--what train: share of push transitions in sampled batches assumed "
                        "for push-maps=push-transitions and needed (default 0.56, measured)")
    p.add_argument("--bootstrap-share", type=float, default=None,
                   help="--what train: share of sampled transitions that are bootstrapping "
                        "pushes (r > 0, not done), assumed for push-maps=needed (default 0.25, "
                        "measured in TSUS's first stage at the cpu preset)")
    p.add_argument("--h100-share", type=float, default=None,
                   help="--what train: share of the H100 bf16 peak assumed for every row (default: "
                        "each update's share measured on one H200: HCLM 0.29 with push maps "
                        "batch, 0.077 push-transitions; BC with the fft correlation 0.185 Transporter, "
                        "0.090 two-stream, with conv 0.046-0.048)")
    p.add_argument("--replay-batches", default="preset",
                   help="--what train: HCLM replay batch sizes (preset: the preset's own, 8 at "
                        "default); each row's updates per env step are scaled to sample as many "
                        "transitions per world-step (bench_train.scaled_batch), e.g. "
                        "preset,16,32 on a GPU")
    p.add_argument("--act-chunks", default="preset,0",
                   help="--what train: the HRLConfig.act_chunk values whose HCLM acting is "
                        "timed (preset: the preset's own; 0: every network on every world, "
                        "which ran out of memory at the default preset on an H100 and an H200)")
    p.add_argument("--profile", default=None, metavar="DIR",
                   help="--what train with --iters > 0: write a Perfetto trace of two more "
                        "updates of each row under DIR (one subdirectory per row)")
    p.add_argument("--env-steps-per-s", type=float, default=None,
                   help="--what train: every env world-step at this fixed rate on the GPU "
                        "(default: the batched env seconds measured alone on one H200, scaled "
                        "to an H100; 26.8 is the cluttered oracle rate measured while sharing "
                        "that GPU)")
    cli_types.add_settings_arguments(
        p, "env.* (EnvConfig, e.g. env.primitive.settle_steps=60), scene.* (SceneConfig, e.g. "
           "scene.solver_iterations=6; after --timestep), and for --what oracle task.* (each "
           "task's config, e.g. task.clutter.n_additional=8); not for --what train")
    args = p.parse_args(argv)
    try:  # several processes (JAX_COORDINATOR_ADDRESS etc.): before any other JAX work
        from hclm_jax import sharding

        sharding.maybe_initialize_distributed()
    except ValueError as e:
        p.error(str(e))
    if args.what in ("train", "devices") and (args.settings or args.list_settings):
        p.error(f"--set and --list-settings apply to --what env and oracle; --what {args.what} "
                "benchmarks the presets' configs")
    if args.what == "train":
        from experiments import bench_train as bt

        try:
            presets = bt.parse_list(args.presets, ("small", "cpu", "default"), "--presets")
            algs = bt.parse_list(args.algorithms, bt.ALGORITHMS, "--algorithms")
            modes = bt.parse_list(args.online_rotations, ("touched", "all"), "--online-rotations")
            maps = [None if m == "preset" else m for m in bt.parse_list(
                args.push_maps, ("preset", "push-transitions", "batch", "needed"),
                "--push-maps")]
            chunks = bt.parse_chunks(args.act_chunks)
            batches = bt.parse_batches(args.replay_batches)
            corrs = [None if c == "preset" else c for c in bt.parse_list(
                args.correlations, ("preset", "conv", "fft"), "--correlations")]
        except ValueError as e:
            p.error(str(e))
        share = args.h100_share
        rate = args.env_steps_per_s
        push_share = bt.PUSH_SHARE if args.push_share is None else args.push_share
        boot_share = bt.BOOTSTRAP_SHARE if args.bootstrap_share is None else args.bootstrap_share
        if ((share is not None and not 0 < share <= 1) or (rate is not None and rate <= 0)
                or args.iters < 0 or not 0 <= push_share <= 1
                or not 0 <= boot_share <= push_share):
            p.error("--h100-share must be in (0, 1], --push-share in [0, 1], --bootstrap-share "
                    "in [0, --push-share], --env-steps-per-s > 0 and --iters >= 0")
        if args.profile is not None and args.iters == 0:
            p.error("--profile traces timed updates: give --iters > 0")
        train_tasks = _train_tasks(p, args.tasks, args.reproject is not None)
        if args.reproject is not None:
            try:
                bt.reproject(args.reproject, train_tasks, args.out, _record, share=share,
                             env_steps_per_s=rate)
            except (OSError, ValueError) as e:
                p.error(f"--reproject: {e}")
            return
        _runtime().enable_compilation_cache()
        bt.run(presets, algs, modes, args.iters, args.out, share=share,
               env_steps_per_s=rate, push_maps=maps, push_share=push_share, record=_record,
               profile=args.profile, act_chunks=chunks, correlations=corrs,
               bootstrap_share=boot_share, tasks=train_tasks, replay_batches=batches)
        return
    if args.what == "devices":
        import jax

        n = jax.local_device_count()
        try:
            counts = ([1, n] if n > 1 else [1]) if args.devices is None else [
                int(c) for c in args.devices.split(",") if c.strip()]
            sizes = [int(c) for c in args.batch_sizes.split(",") if c.strip()]
        except ValueError:
            p.error("--devices and --batch-sizes must be comma-separated integers")
        if not counts or min(counts) < 1 or max(counts) > n:
            p.error(f"--devices must list counts from 1 to the {n} local devices (fake CPU "
                    "devices: XLA_FLAGS=--xla_force_host_platform_device_count=N)")
        if len(sizes) != 1 or sizes[0] < 1 or args.iters < 1 or args.blocks < 1:
            p.error("--what devices takes one --batch-sizes value, and --iters, --blocks >= 1")
        bad = [c for c in counts if sizes[0] % c]
        if bad:
            p.error(f"--batch-sizes {sizes[0]} must be a multiple of every device count ({bad})")
        _runtime().enable_compilation_cache()
        bench_devices(counts, sizes[0], args.blocks, args.iters, args.out)
        return
    if args.what == "oracle":
        from hclm_jax.env import tasks

        names = tasks.names() if args.tasks is None else [t for t in args.tasks.split(",") if t]
        bad = [t for t in names if t not in tasks.names()]
        if bad:
            p.error(f"unknown task(s) {', '.join(bad)}; valid tasks: {', '.join(tasks.names())}")
        if args.episodes < 1 or args.batch_size < 1:
            p.error("--episodes and --batch-size must be >= 1")
        roots = cli_types.check_env_settings(p, args, names)
        _runtime().enable_compilation_cache()
        bench_oracle(names, args.episodes, args.batch_size, args.out,
                     roots if args.settings else None, args.settings)
        return
    try:
        sizes = [int(s) for s in args.batch_sizes.split(",") if s.strip()]
    except ValueError:
        p.error(f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}")
    if not sizes or min(sizes) < 1:
        p.error("--batch-sizes must list positive integers")
    if args.blocks < 1 or args.iters < 1:
        p.error("--blocks and --iters must be >= 1")
    if args.timestep is not None and not 0 < args.timestep <= 0.01:
        p.error("--timestep must be in (0, 0.01] (the servos are unstable beyond 0.01 s)")
    roots = cli_types.check_env_settings(p, args, [None], timestep_scene(args.timestep))[0]
    _runtime().enable_compilation_cache()
    bench_env(sizes, args.blocks, args.iters, args.out, args.timestep,
              roots if args.settings else None, args.settings)


if __name__ == "__main__":
    main()
