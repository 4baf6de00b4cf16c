"""Pictures of a scene: the heightmap (colour and height) and, where MuJoCo's renderer works
headless (``MUJOCO_GL=egl``), a perspective view; ``--gif`` records a short episode of random
primitives from the perspective camera.

    python -m experiments.render [--task NAME] [--seed 0] [--out renders] [--gif] [--steps 4]
        [--set KEY=VALUE ...] [--list-settings]
    python -m experiments.render --checkpoint RUN [--task NAME] [--seed S] --gif

``--task`` takes any registered task name, or ``blocks`` (12 loose blocks, the default). Files:
``OUT/<task>_seed<S>_heightmap.png``, ``..._view.png`` and, with ``--gif``, ``..._episode.gif``.

With ``--checkpoint`` (a BC run of ``experiments.train --method
transporter|two-stream|romannet-bc`` or an HCLM run) the GIF shows a greedy episode of that
policy on test seed ``--seed`` (default: the first test seed) of its task (or ``--task``): one
heightmap frame per step with the chosen primitive drawn on it (pick&place: pick circle red,
place circle green with the rotation bin; push: a yellow arrow from its start along its
direction), and the last frame with the outcome.
Files: ``OUT/<task>_<run name>_seed<S>_policy.gif`` and the frames as one PNG strip.

``--set`` changes the scene of a task (not of a ``--checkpoint`` episode, which runs the run's
own settings), dotted: ``task.*`` (the task's config; not for ``blocks``), ``env.*``
(``EnvConfig``) and ``scene.*`` (``SceneConfig``); ``--list-settings`` prints every key.

Imports of the package, NumPy and PIL are deferred into the functions that need them, so that
``--help`` and argument errors do not wait for the networks and the training code; the one
package module they load is ``hclm_jax.env.tasks`` for the task list (it starts MuJoCo-MJX and
JAX).
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hclm_jax  # noqa: E402,F401  (XLA:CPU deadlock guard)
from experiments import cli_types  # noqa: E402


def heightmap_image(obs):
    """[320, 160] heightmap -> [320, 320, 3] uint8: colour beside a grey-scale height image,
    both drawn with world +y up (row 0 of the array is y_min, so the image is flipped)."""
    import numpy as np

    from hclm_jax import workspace as ws

    rgb = np.asarray(obs.rgb)[::-1]
    h = np.asarray(obs.height)[::-1]
    grey = np.clip(h / ws.Z_BOUNDS[1] * 255 * 3, 0, 255).astype(np.uint8)
    return np.concatenate([rgb, np.repeat(grey[..., None], 3, axis=-1)], axis=1)


def make_task(name: str, config=None):
    """Task ``name`` (``config``: its task config, None: the default), or 12 loose blocks for
    ``blocks`` (no config)."""
    from hclm_jax.env import tasks
    from hclm_jax.env.task import BlocksTask

    if name == "blocks":
        return BlocksTask(n_blocks=12)
    return tasks.make(name, config)


def world_model(scene, fields):
    """A copy of ``scene.mj_model`` carrying one world's episode fields (``env.ModelFields``:
    the colours, sizes and offsets drawn at reset), so that MuJoCo's renderer shows the blocks
    as the heightmap does; ``fields`` None: the scene's own model."""
    import numpy as np

    if fields is None:
        return scene.mj_model
    m = copy.deepcopy(scene.mj_model)
    for name in ("geom_rgba", "geom_size", "geom_pos", "geom_rbound", "geom_aabb"):
        value = np.asarray(getattr(fields, name), np.float64)
        getattr(m, name)[:] = value.reshape(getattr(m, name).shape)
    return m


def perspective_frames(scene, qpos_list, mocap, size=(480, 640), fields=None):
    """Render qpos vectors (static objects at ``mocap`` = (mocap_pos, mocap_quat)) with the
    scene's 'perspective' camera and the world's colours and sizes (``fields``, an
    ``env.ModelFields`` of one world); None if no GL backend is available."""
    import mujoco
    import numpy as np

    model = world_model(scene, fields)
    try:
        renderer = mujoco.Renderer(model, height=size[0], width=size[1])
    except Exception as e:  # noqa: BLE001  (no GL backend on this machine)
        print(f"perspective view skipped: MuJoCo's renderer is unavailable ({e})", file=sys.stderr)
        return None
    d = mujoco.MjData(model)
    d.mocap_pos[:], d.mocap_quat[:] = np.asarray(mocap[0]), np.asarray(mocap[1])
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1  # the robot (group 3) is hidden by default
    frames = []
    for q in qpos_list:
        d.qpos[:] = np.asarray(q)
        mujoco.mj_forward(model, d)
        renderer.update_scene(d, camera="perspective", scene_option=option)
        frames.append(renderer.render().copy())
    renderer.close()
    return frames


def annotate(image, action, scale: int = 1, text: str = ""):
    """Draw an ``env.Action`` (one world) on a ``heightmap_image`` (PIL image, flipped rows)."""
    import numpy as np
    from PIL import ImageDraw

    from hclm_jax import workspace as ws
    from hclm_jax.env.env import PUSH
    from hclm_jax.env.primitives import PrimitiveConfig

    draw = ImageDraw.Draw(image)
    h = ws.IMAGE_SHAPE[0]

    def xy(p):  # array pixel (row, col) -> image point (x, y) after the vertical flip
        return (int(p[1]) * scale, (h - 1 - int(p[0])) * scale)

    p0, p1 = np.asarray(action.p0), np.asarray(action.p1)
    r = 4 * scale
    if int(action.primitive) == PUSH:
        x0, y0 = xy(p0)
        theta = float(ws.bin_to_angle(int(action.rot), ws.PUSH_ROTATIONS))
        length = PrimitiveConfig().push_length / ws.PIXEL_SIZE * scale
        x1, y1 = x0 + length * np.cos(theta), y0 - length * np.sin(theta)  # +y is up
        draw.line([(x0, y0), (x1, y1)], fill=(255, 220, 0), width=2 * scale)
        draw.ellipse([x0 - r, y0 - r, x0 + r, y0 + r], outline=(255, 220, 0), width=scale)
        label = f"push bin {int(action.rot)}"
    else:
        for p, colour in ((p0, (255, 40, 40)), (p1, (40, 255, 40))):
            x, y = xy(p)
            draw.ellipse([x - r, y - r, x + r, y + r], outline=colour, width=2 * scale)
        label = f"pick&place rot {int(action.rot)}"
    draw.text((4, 4), f"{text} {label}".strip(), fill=(255, 255, 255))
    return image


def policy_episode(checkpoint, task_name, seed):
    """(task name, [(obs, Action)] per executed step, final obs, success) of a greedy episode
    of the BC or HCLM policy in ``checkpoint`` on ``seed`` (None: the first test seed)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from hclm_jax.env import tasks
    from hclm_jax.env.env import Env
    from hclm_jax.training import hrl_train, romannet_bc_train, rollout, seeds

    seed = int(seeds.test_seeds(1)[0]) if seed is None else seed
    reset_keys, policy_keys = rollout.episode_keys(np.array([seed]))
    if hrl_train.is_hclm_checkpoint(checkpoint):
        state_, config, _, task_name, policy, _ = hrl_train.load_run(checkpoint, task_name)
        rt = hrl_train._runtime_for(task_name, config, policy)
        b = config.num_envs
        state = rt.reset(jnp.repeat(reset_keys, b, axis=0))
        zero = jnp.float32(0.0)

        def act(t, st):
            action, _ = rt.policy(state_.variables, jax.random.fold_in(policy_keys[0], t), st,
                                  zero, zero)
            return action, rt.step(st, action)[0]
    else:
        # A BC run of any method (transporter, two-stream, romannet-bc).
        agent, config, _ = romannet_bc_train.load_bc_agent(checkpoint, "best")
        task_name = task_name or config.task
        env = Env(tasks.make(task_name))
        step = jax.jit(jax.vmap(env.step))
        state = jax.jit(jax.vmap(env.reset))(reset_keys)
        policy = jax.jit(jax.vmap(lambda k, s: agent.rollout_policy(agent.variables, k, s)))

        def act(t, st):
            action, _ = policy(jax.random.split(jax.random.fold_in(policy_keys[0], t), 1), st)
            return action, step(st, action)

    first = lambda tree: jax.tree.map(lambda x: np.asarray(x[0]), tree)  # noqa: E731
    steps = []
    for t in range(int(tasks.make(task_name).max_steps)):
        if bool(np.asarray(state.done)[0]):
            break
        action, new = act(t, state)
        steps.append((first(state.obs), first(action)))
        state = new
    return task_name, steps, first(state.obs), bool(np.asarray(state.success)[0]), seed


def render_policy(args) -> None:
    from PIL import Image, ImageDraw

    task_name, steps, final_obs, success, seed = policy_episode(args.checkpoint, args.task_name,
                                                                args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = []
    for i, (obs, action) in enumerate(steps):
        im = Image.fromarray(heightmap_image(obs)).resize((640, 640), Image.NEAREST)
        frames.append(annotate(im, action, scale=2, text=f"step {i + 1}:"))
    last = Image.fromarray(heightmap_image(final_obs)).resize((640, 640), Image.NEAREST)
    ImageDraw.Draw(last).text((4, 4), f"after {len(steps)} steps: "
                              f"{'success' if success else 'not solved'}", fill=(255, 255, 255))
    frames.append(last)
    stem = f"{task_name}_{Path(args.checkpoint).resolve().name}_seed{seed}"
    gif = out / f"{stem}_policy.gif"
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=900, loop=0)
    strip = Image.new("RGB", (640 * len(frames), 640))
    for i, f in enumerate(frames):
        strip.paste(f, (640 * i, 0))
    strip.save(out / f"{stem}_policy.png")
    print(f"wrote {gif} and {out / f'{stem}_policy.png'} ({len(steps)} steps, "
          f"{'success' if success else 'not solved'})")


def main(argv=None):
    from hclm_jax.env import tasks

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="blocks", help="task name or 'blocks' (default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="renders", help="output directory (default: renders)")
    p.add_argument("--gif", action="store_true", help="also record an episode of random primitives")
    p.add_argument("--steps", type=int, default=4, help="primitives in the --gif episode (default 4)")
    p.add_argument("--checkpoint", default=None, metavar="RUN",
                   help="render a greedy test episode of this trained BC or HCLM run (with --gif)")
    cli_types.add_settings_arguments(
        p, "task.* (the task's config; not for blocks), env.* (EnvConfig), scene.* (SceneConfig), "
           "e.g. task.clutter.n_additional=12 or env.primitive.push_length=0.12; not with --checkpoint")
    args = p.parse_args(argv)
    valid = ("blocks",) + tasks.names()
    task_given = any(a == "--task" or a.startswith("--task=") for a in (argv or sys.argv[1:]))
    if args.task not in valid:
        p.error(f"unknown task {args.task!r}; valid: {', '.join(valid)}")
    if args.steps < 1:
        p.error("--steps must be >= 1")
    if ((Path(args.out).exists() and not Path(args.out).is_dir())
            or Path(args.out).suffix.lower() in (".png", ".gif", ".jpg", ".jpeg")):
        p.error(f"--out {args.out} looks like a file; --out names a directory for the pictures")
    if args.checkpoint is not None and (args.settings or args.list_settings):
        p.error("--set and --list-settings apply to a task's scene; a --checkpoint episode runs "
                "the run's own settings")
    roots = cli_types.check_env_settings(p, args, [None if args.task == "blocks" else args.task])[0]
    from hclm_jax import runtime

    runtime.enable_compilation_cache()
    if args.checkpoint is not None:
        from hclm_jax.training import checkpoints

        if not args.gif:
            p.error("--checkpoint renders an episode: add --gif")
        if args.task == "blocks" and task_given:
            p.error("--checkpoint needs a task of the run's kind, not 'blocks'")
        args.task_name = args.task if task_given else None
        args.seed = args.seed if any(a.startswith("--seed") for a in (argv or sys.argv[1:])) else None
        try:
            render_policy(args)
        except checkpoints.CheckpointError as e:  # missing or corrupt
            print("error: " + " ".join(str(e).split()), file=sys.stderr)
            sys.exit(1)
        except ValueError as e:  # not a policy run, or a task the run was not trained for
            print("error: " + " ".join(str(e).split()), file=sys.stderr)
            sys.exit(2)
        return

    import jax
    import numpy as np
    from PIL import Image

    from experiments.bench import random_actions
    from hclm_jax.env import env as E

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = E.Env(make_task(args.task, roots.get("task")), roots["env"], roots["scene"])
    stem = f"{args.task}_seed{args.seed}"
    state = jax.jit(env.reset)(jax.random.PRNGKey(args.seed))
    mocap = (state.pstate.data.mocap_pos, state.pstate.data.mocap_quat)
    Image.fromarray(heightmap_image(state.obs)).save(out / f"{stem}_heightmap.png")
    print(f"wrote {out / f'{stem}_heightmap.png'}")
    frames = perspective_frames(env.scene, [state.pstate.data.qpos], mocap, fields=state.fields)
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
    frames = perspective_frames(env.scene, qpos, mocap, fields=state.fields)
    if frames is None:
        frames = maps
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(out / f"{stem}_episode.gif", save_all=True, append_images=imgs[1:], duration=40, loop=0)
    print(f"wrote {out / f'{stem}_episode.gif'} ({len(imgs)} frames)")


if __name__ == "__main__":
    main()
