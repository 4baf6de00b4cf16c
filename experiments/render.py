"""Pictures of a scene: the heightmap (colour and height) and, where MuJoCo's renderer works
headless (``MUJOCO_GL=egl``), a perspective view; ``--gif`` records a short episode of random
primitives from the perspective camera.

    python -m experiments.render [--task NAME] [--seed 0] [--out renders] [--gif] [--steps 4]

``--task`` takes any registered task name, or ``blocks`` (12 loose blocks, the default). Files:
``OUT/<task>_seed<S>_heightmap.png``, ``..._view.png`` and, with ``--gif``, ``..._episode.gif``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hclm_jax  # noqa: E402,F401  (XLA:CPU deadlock guard)
from hclm_jax import runtime  # noqa: E402


def heightmap_image(obs):
    """[320, 160] heightmap -> [320, 320, 3] uint8: colour beside a grey-scale height image,
    both drawn with world +y up (row 0 of the array is y_min, so the image is flipped)."""
    import numpy as np

    from hclm_jax import workspace as ws

    rgb = np.asarray(obs.rgb)[::-1]
    h = np.asarray(obs.height)[::-1]
    grey = np.clip(h / ws.Z_BOUNDS[1] * 255 * 3, 0, 255).astype(np.uint8)
    return np.concatenate([rgb, np.repeat(grey[..., None], 3, axis=-1)], axis=1)


def make_task(name: str):
    from hclm_jax.env import tasks
    from hclm_jax.env.task import BlocksTask

    if name == "blocks":
        return BlocksTask(n_blocks=12)
    return tasks.make(name)


def perspective_frames(scene, qpos_list, mocap, size=(480, 640)):
    """Render qpos vectors (static objects at ``mocap`` = (mocap_pos, mocap_quat)) with the
    scene's 'perspective' camera; None if no GL backend is available."""
    import mujoco
    import numpy as np

    try:
        renderer = mujoco.Renderer(scene.mj_model, height=size[0], width=size[1])
    except Exception as e:  # noqa: BLE001  (no GL backend on this machine)
        print(f"perspective view skipped: MuJoCo's renderer is unavailable ({e})", file=sys.stderr)
        return None
    d = mujoco.MjData(scene.mj_model)
    d.mocap_pos[:], d.mocap_quat[:] = np.asarray(mocap[0]), np.asarray(mocap[1])
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1  # the robot (group 3) is hidden by default
    frames = []
    for q in qpos_list:
        d.qpos[:] = np.asarray(q)
        mujoco.mj_forward(scene.mj_model, d)
        renderer.update_scene(d, camera="perspective", scene_option=option)
        frames.append(renderer.render().copy())
    renderer.close()
    return frames


def main(argv=None):
    from hclm_jax.env import tasks

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="blocks", help="task name or 'blocks' (default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="renders", help="output directory (default: renders)")
    p.add_argument("--gif", action="store_true", help="also record an episode of random primitives")
    p.add_argument("--steps", type=int, default=4, help="primitives in the --gif episode (default 4)")
    args = p.parse_args(argv)
    valid = ("blocks",) + tasks.names()
    if args.task not in valid:
        p.error(f"unknown task {args.task!r}; valid: {', '.join(valid)}")
    if args.steps < 1:
        p.error("--steps must be >= 1")
    runtime.enable_compilation_cache()

    import jax
    import numpy as np
    from PIL import Image

    from experiments.bench import random_actions
    from hclm_jax.env import env as E

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = E.Env(make_task(args.task))
    stem = f"{args.task}_seed{args.seed}"
    state = jax.jit(env.reset)(jax.random.PRNGKey(args.seed))
    mocap = (state.pstate.data.mocap_pos, state.pstate.data.mocap_quat)
    Image.fromarray(heightmap_image(state.obs)).save(out / f"{stem}_heightmap.png")
    print(f"wrote {out / f'{stem}_heightmap.png'}")
    frames = perspective_frames(env.scene, [state.pstate.data.qpos], mocap)
    if frames:
        Image.fromarray(frames[0]).save(out / f"{stem}_view.png")
        print(f"wrote {out / f'{stem}_view.png'}")
    if not args.gif:
        return
    traced = jax.jit(env.step_with_trace)
    key = jax.random.PRNGKey(args.seed + 1)
    qpos = [np.asarray(state.pstate.data.qpos)]
    maps = [heightmap_image(state.obs)]
    for _ in range(args.steps):
        key, k = jax.random.split(key)
        a = jax.tree.map(lambda x: x[0], random_actions(k, jax.tree.map(lambda x: x[None], state.obs)))
        state, trace = traced(state, a)
        qpos.extend(np.asarray(trace)[::3])
        maps.append(heightmap_image(state.obs))
    frames = perspective_frames(env.scene, qpos, mocap)
    if frames is None:
        frames = maps
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(out / f"{stem}_episode.gif", save_all=True, append_images=imgs[1:], duration=40, loop=0)
    print(f"wrote {out / f'{stem}_episode.gif'} ({len(imgs)} frames)")


if __name__ == "__main__":
    main()
