"""Orbax checkpoints of a training run: one step directory each, keep the best and the latest.

Layout of a checkpoint directory (STYLE "Training"; DESIGN section 8, 11)::

    DIR/config.json              what is needed to rebuild the networks (and the run's config)
    DIR/step_00001000/state/     the train state pytree, written by orbax
    DIR/step_00001000/meta.json  {"step", "metrics", "format_version", "wall_time"}
    DIR/step_00001000/resume/    optional: what only continuing the run needs (an HCLM run's
                                 replay and worlds), kept at the newest step only

``meta.json`` is written last, after orbax has finished: a step directory without it (a run
killed while saving) is incomplete, ignored by ``steps()`` and refused by ``restore``; saving
that step again replaces it (the resumed run redoes the step). Removing a step deletes its
``meta.json`` first, so a run killed while pruning leaves an incomplete directory, never a
half-deleted step that looks complete; the next pruning removes it.

Retention: after each save the manager keeps the ``keep_latest`` newest steps and the best step
by ``metric`` (``mode`` "max" or "min"; ties keep the earlier step), and the best step by each
metric of ``also_keep`` (a several-seed run's per-seed validation), and removes other complete
steps that it or an earlier run of this directory wrote, incomplete steps older than the newest
complete one, and the ``resume`` item of every step but the newest. It never overwrites a
complete step: saving a step that already exists, or opening a directory whose ``config.json``
differs from the given config, raises ``CheckpointError`` (the run directory is left as it was).

Restoring needs a target pytree (arrays or ``jax.ShapeDtypeStruct``) of the same structure, e.g.
``jax.eval_shape`` of the state initialiser: the restored tree has the target's structure
(optax state NamedTuples included) and bit-identical leaves. The ``resume`` item may hold
zero-size arrays (an MJX state does), which orbax refuses to write: they are left out and
rebuilt as zeros from the target.

Several processes (``hclm_jax.sharding``, issue 16 item 3): every process calls ``save`` (orbax
coordinates the write of the one copy); the JSON files (``write_json``: config, meta, results)
are written, and old steps removed, by process 0 only, and the processes wait for each other
after each of these so that none reads a directory another is still changing. The checkpoint
directory must be one shared path of every host.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
import time
import types
import typing
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from hclm_jax import sharding

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
META_FILE = "meta.json"
STATE_DIR = "state"
RESUME_DIR = "resume"
STEP_PREFIX = "step_"


class CheckpointError(Exception):
    """A checkpoint directory is missing, incomplete, corrupt, or does not match the config."""


# -- config <-> JSON -----------------------------------------------------------------------------

def to_jsonable(obj: Any) -> Any:
    """Dataclasses (nested), tuples, paths and NumPy scalars -> plain JSON values."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _convert(tp, value):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value) if len(args) == 1 else value
    if dataclasses.is_dataclass(tp):
        return from_jsonable(tp, value)
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v) for v in value)
        return tuple(_convert(a, v) for a, v in zip(args, value)) if args else tuple(value)
    if tp is tuple and isinstance(value, list):
        return tuple(value)
    return value


def from_jsonable(cls, data: dict):
    """Rebuild dataclass ``cls`` (nested dataclasses, tuples, optionals) from ``to_jsonable``.

    Raises:
      CheckpointError naming unknown or missing fields.
    """
    if not isinstance(data, dict):
        raise CheckpointError(f"{cls.__name__}: expected a JSON object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise CheckpointError(f"{cls.__name__}: unknown fields {unknown} (valid: {sorted(names)})")
    kwargs = {k: _convert(hints[k], v) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{cls.__name__}: cannot rebuild from the saved config: {e}") from e


def _diff(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            p = f"{path}.{k}" if path else str(k)
            if k not in a or k not in b:
                out.append(f"{p}: {'missing' if k not in a else a[k]!r} vs {'missing' if k not in b else b[k]!r}")
            else:
                out.extend(_diff(a[k], b[k], p))
        return out
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``to_jsonable(obj)`` to ``path`` atomically (a temporary file, then a rename), so a
    run killed mid-write leaves the old file or the new one, never half of one. With several
    processes only process 0 writes (``sharding.is_main_process``)."""
    if not sharding.is_main_process():
        return
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(obj), indent=2, sort_keys=True))
    os.replace(tmp, path)


def run_tree(train_state, epoch, key, episodes_started, env_steps, updates) -> dict:
    """The replay-free state of a training run that its checkpoints hold (HCLM, RoManNet):
    the train state, the run key (uint32 [2]) and int32 scalar counters."""
    i32 = lambda v: jax.numpy.asarray(v, jax.numpy.int32)  # noqa: E731
    return {"train_state": train_state, "epoch": i32(epoch),
            "rng": jax.numpy.asarray(key, jax.numpy.uint32),
            "episodes_started": i32(episodes_started), "env_steps": i32(env_steps),
            "updates": i32(updates)}


def unpack_run_tree(tree: dict) -> tuple[Any, int, jax.Array, int, int, int]:
    """``run_tree``'s inverse on a restored tree: (train state as device arrays, epoch, run key,
    episodes started, env steps, updates)."""
    train_state = jax.tree_util.tree_map(jax.numpy.asarray, tree["train_state"])
    return (train_state, int(tree["epoch"]), jax.numpy.asarray(tree["rng"], jax.numpy.uint32),
            int(tree["episodes_started"]), int(tree["env_steps"]), int(tree["updates"]))


def results_path(run_dir: str | os.PathLike, resume: bool, name: str = "results.json") -> Path:
    """``run_dir / name``, the results file a training run writes last; raises FileExistsError
    if it exists and ``resume`` is False, so a finished run is never overwritten."""
    path = Path(run_dir) / name
    if path.exists() and not resume:
        raise FileExistsError(f"{path} exists; choose another run directory or resume (--resume)")
    return path


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"missing {path}") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"corrupt {path}: {e}") from e


def load_config(directory: str | os.PathLike) -> dict:
    """The ``config.json`` of a checkpoint directory (or of the one holding a step directory)."""
    root = checkpoint_root(directory)
    data = _read_json(root / CONFIG_FILE)
    if not isinstance(data, dict) or data.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{root / CONFIG_FILE}: checkpoint format_version {data.get('format_version') if isinstance(data, dict) else None!r}, "
            f"expected {FORMAT_VERSION}")
    return data["config"]


def checkpoint_root(directory: str | os.PathLike) -> Path:
    """``directory`` itself if it holds ``config.json``, its parent for a step directory."""
    d = Path(directory)
    if not d.exists():
        raise CheckpointError(f"no checkpoint directory at {d}")
    if (d / CONFIG_FILE).exists():
        return d
    if d.name.startswith(STEP_PREFIX) and (d.parent / CONFIG_FILE).exists():
        return d.parent
    if (d / "checkpoints" / CONFIG_FILE).exists():  # a run directory
        return d / "checkpoints"
    raise CheckpointError(f"{d} is not a checkpoint directory (no {CONFIG_FILE})")


# -- manager -------------------------------------------------------------------------------------

def _drop_closed_loop_callbacks() -> None:
    """After a failed restore, drop the ``RuntimeError: Event loop is closed`` that each of
    orbax's still-running tensorstore reads raises when it reports back to the asyncio loop the
    failure already closed (about a thousand tracebacks through ``sys.unraisablehook`` for one
    corrupt checkpoint). Every other unraisable exception still reaches the previous hook."""
    previous = sys.unraisablehook
    if getattr(previous, "_drops_closed_loop", False):
        return

    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
            return
        previous(unraisable)

    hook._drops_closed_loop = True
    sys.unraisablehook = hook


def _step_dir(root: Path, step: int) -> Path:
    return root / f"{STEP_PREFIX}{step:08d}"


class CheckpointManager:
    """Saves and restores train states under ``directory`` (module docstring).

    Args:
      directory: checkpoint root (created if missing).
      config: JSON-able dict (or dataclass) of what is needed to rebuild the networks. Written to
        ``config.json`` on first use; later opens must pass an equal config (``None`` reads it).
      metric: name of the metric in ``save(..., metrics)`` that selects the best checkpoint.
      mode: "max" or "min".
      keep_latest: number of newest steps kept besides the best (>= 1).
      also_keep: further metric names whose best steps retention keeps too (same ``mode``):
        a several-seed run keeps each seed's own best step (``eval/seed_S/success_rate``)
        beside the best by the mean over seeds, so that each seed can be tested where its own
        validation peaked (``best_step(name)``).
    """

    def __init__(self, directory: str | os.PathLike, config: Any = None,
                 metric: str = "eval/success_rate", mode: str = "max", keep_latest: int = 1,
                 also_keep: tuple[str, ...] = ()):
        if mode not in ("max", "min"):
            raise ValueError(f"mode must be 'max' or 'min', got {mode!r}")
        if not isinstance(keep_latest, int) or keep_latest < 1:
            raise ValueError(f"keep_latest must be a positive int, got {keep_latest!r}")
        # Absolute: orbax refuses relative paths (a run directory such as runs/TASK-METHOD is
        # relative to where the user started the command).
        self.root = Path(directory).absolute()
        self.metric, self.mode, self.keep_latest = metric, mode, keep_latest
        self.also_keep = tuple(also_keep)
        cfg_path = self.root / CONFIG_FILE
        if config is None:
            self.config = load_config(self.root)
        else:
            self.config = to_jsonable(config)
            if cfg_path.exists():
                saved = load_config(self.root)
                diff = _diff(saved, json.loads(json.dumps(self.config)))
                if diff:
                    raise CheckpointError(
                        f"{cfg_path} was written with a different config ({len(diff)} differences; "
                        f"saved vs given): " + "; ".join(diff[:8])
                        + ". Use another directory, or the same config to resume.")
            else:
                self.root.mkdir(parents=True, exist_ok=True)
                write_json(cfg_path, {"format_version": FORMAT_VERSION, "config": self.config})
            sharding.sync("checkpoints-config")
        self._checkpointer = ocp.StandardCheckpointer()

    # queries
    def steps(self) -> list[int]:
        """Complete steps (with ``meta.json``), ascending."""
        out = []
        for p in self.root.glob(f"{STEP_PREFIX}*"):
            step = _step_number(p)
            if step is not None and (p / META_FILE).exists():
                out.append(step)
        return sorted(out)

    def meta(self, step: int) -> dict:
        return _read_json(_step_dir(self.root, step) / META_FILE)

    def latest_step(self) -> int | None:
        s = self.steps()
        return s[-1] if s else None

    def best_step(self, metric: str | None = None) -> int | None:
        """Best complete step by ``metric`` (default: the manager's ``metric``; earliest on
        ties); the latest if no step has it."""
        metric = self.metric if metric is None else metric
        best, best_v = None, None
        for s in self.steps():
            v = self.meta(s).get("metrics", {}).get(metric)
            if v is None or not np.isfinite(v):
                continue
            better = best_v is None or (v > best_v if self.mode == "max" else v < best_v)
            if better:
                best, best_v = s, v
        return best if best is not None else self.latest_step()

    # save / restore
    def save(self, step: int, state: Any, metrics: dict | None = None,
             resume: Any = None) -> Path:
        """Write ``state`` as step ``step`` with ``metrics`` (and the optional ``resume`` pytree,
        what only continuing the run needs), then apply retention. An incomplete directory of
        ``step`` (a killed save) is replaced."""
        step = int(step)
        path = _step_dir(self.root, step)
        if (path / META_FILE).exists():
            raise CheckpointError(f"checkpoint {path} already exists; not overwriting it")
        state = sharding.to_host(state)
        resume = None if resume is None else _nonempty_leaves(sharding.to_host(resume))
        if path.exists() and sharding.is_main_process():
            shutil.rmtree(path)
        sharding.sync(f"checkpoints-clear-{step}")
        try:
            self._checkpointer.save(path / STATE_DIR, state)
            if resume is not None:
                self._checkpointer.save(path / RESUME_DIR, resume)
            self._checkpointer.wait_until_finished()
        except Exception as e:  # orbax raises various types
            raise CheckpointError(f"failed to write checkpoint {path}: {e}") from e
        write_json(path / META_FILE, {
            "format_version": FORMAT_VERSION, "step": step,
            "metrics": to_jsonable(dict(metrics or {})), "wall_time": time.time()})
        if sharding.is_main_process():
            self._prune()
        sharding.sync(f"checkpoints-saved-{step}")
        return path

    def _prune(self) -> None:
        steps = self.steps()
        keep = set(steps[-self.keep_latest:])
        for metric in (self.metric, *self.also_keep):
            best = self.best_step(metric)
            if best is not None:
                keep.add(best)
        for s in steps:
            if s not in keep:
                _remove_step(_step_dir(self.root, s))
            elif s != steps[-1] and (_step_dir(self.root, s) / RESUME_DIR).exists():
                shutil.rmtree(_step_dir(self.root, s) / RESUME_DIR)
        for p in self.root.glob(f"{STEP_PREFIX}*"):  # remnants of killed saves or prunings
            s = _step_number(p)
            if s is not None and steps and s < steps[-1] and not (p / META_FILE).exists():
                shutil.rmtree(p)

    def resolve(self, step: int | str | None = "latest") -> int:
        """A step number from ``step``: an int, "latest" (or None) or "best"."""
        if step in (None, "latest"):
            s = self.latest_step()
        elif step == "best":
            s = self.best_step()
        else:
            s = int(step)
        if s is None:
            raise CheckpointError(f"no complete checkpoint in {self.root}")
        return s

    def _complete_step(self, step: int | str | None) -> tuple[Path, dict]:
        s = self.resolve(step)
        path = _step_dir(self.root, s)
        if not (path / META_FILE).exists():
            raise CheckpointError(f"checkpoint {path} is missing or incomplete (no {META_FILE})")
        meta = self.meta(s)
        if meta.get("format_version") != FORMAT_VERSION:
            raise CheckpointError(f"{path}: format_version {meta.get('format_version')!r}, "
                                  f"expected {FORMAT_VERSION}")
        return path, meta

    def restore(self, target: Any, step: int | str | None = "latest") -> tuple[Any, dict]:
        """(state with ``target``'s structure, meta dict) of a step ("latest", "best" or int)."""
        path, meta = self._complete_step(step)
        return self._restore_item(path, STATE_DIR, target), meta

    def has_resume(self, step: int | str | None = "latest") -> bool:
        """Whether a complete step ("latest", "best" or int) holds a ``resume`` item."""
        try:
            path, _ = self._complete_step(step)
        except CheckpointError:
            return False
        return (path / RESUME_DIR).exists()

    def restore_resume(self, target: Any, step: int | str | None = "latest") -> Any:
        """The ``resume`` item of a step, with ``target``'s structure (zero-size leaves made as
        zeros of the target's shape and dtype)."""
        path, _ = self._complete_step(step)
        if not (path / RESUME_DIR).exists():
            raise CheckpointError(f"checkpoint {path} holds no {RESUME_DIR} item")
        leaves, treedef = jax.tree_util.tree_flatten(target)
        stored = self._restore_item(path, RESUME_DIR, _nonempty_leaves(target))
        out = [stored[k] if k in stored else np.zeros(np.shape(t), _dtype(t))
               for k, t in zip(_leaf_keys(len(leaves)), leaves)]
        return jax.tree_util.tree_unflatten(treedef, out)

    def _restore_item(self, path: Path, item: str, target: Any) -> Any:
        abstract = jax.tree_util.tree_map(
            lambda a: jax.ShapeDtypeStruct(np.shape(a), np.asarray(a).dtype)
            if not isinstance(a, jax.ShapeDtypeStruct) else a, target)
        try:
            state = self._checkpointer.restore(path / item, abstract)
        except Exception as e:
            _drop_closed_loop_callbacks()
            raise CheckpointError(f"cannot restore checkpoint {path} (corrupt, or saved with a "
                                  f"different network/optimizer structure): {e}") from e
        # Host (NumPy) leaves come back as saved whatever the target says: check them here.
        got = jax.tree_util.tree_leaves_with_path(state)
        want = jax.tree_util.tree_leaves(abstract)
        if len(got) != len(want):
            raise CheckpointError(f"cannot restore checkpoint {path}: {len(got)} arrays saved, "
                                  f"the target has {len(want)}")
        for (p, a), w in zip(got, want):
            if tuple(np.shape(a)) != tuple(w.shape) or np.asarray(a).dtype != np.dtype(w.dtype):
                raise CheckpointError(
                    f"cannot restore checkpoint {path}: {jax.tree_util.keystr(p)} was saved as "
                    f"{np.asarray(a).dtype}{list(np.shape(a))}, the target wants "
                    f"{np.dtype(w.dtype)}{list(w.shape)} (different network/optimizer config?)")
        return state


def _step_number(path: Path) -> int | None:
    try:
        return int(path.name[len(STEP_PREFIX):]) if path.name.startswith(STEP_PREFIX) else None
    except ValueError:
        return None


def _remove_step(path: Path) -> None:
    """Delete a step directory, its ``meta.json`` (the commit marker) first."""
    (path / META_FILE).unlink(missing_ok=True)
    shutil.rmtree(path)


def _leaf_keys(n: int) -> list[str]:
    return [f"{i:06d}" for i in range(n)]


def _nonempty_leaves(tree: Any) -> dict:
    """{leaf index: leaf} of the leaves with at least one element (how a ``resume`` item is
    stored: orbax refuses zero-size arrays)."""
    leaves = jax.tree_util.tree_leaves(tree)
    return {k: leaf for k, leaf in zip(_leaf_keys(len(leaves)), leaves)
            if math.prod(np.shape(leaf)) > 0}


def _dtype(leaf: Any) -> np.dtype:
    return np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
