"""Oracle demonstrations: batched collection and the on-disk dataset format (DESIGN section 8).

Format ``hclm-demos``, version 1. A dataset is a directory::

    DIR/
      meta.json
      episodes/000000.npz
      episodes/000001.npz
      ...

``meta.json`` (UTF-8 JSON object)::

    {"format": "hclm-demos", "format_version": 1,
     "task": "block-insertion",            # registry name (hclm_jax.env.tasks)
     "task_config": {...} | null,          # dataclasses.asdict of the task's config
     "n_episodes": N,
     "seeds": [s_0, ..., s_{N-1}],         # seed of episode i (hclm_jax.training.seeds)
     "created_utc": "2026-12-14T19:00:00Z",
     "image_shape": [320, 160],            # heightmap rows, columns (hclm_jax.workspace)
     "success_only": true}                 # only episodes that reached success are kept

``episodes/%06d.npz`` (episode i, i in [0, N)): a NumPy ``.npz`` archive (``np.savez`` or
``np.savez_compressed``; plain arrays only, readable with ``allow_pickle=False``), T >= 1 steps::

    rgb       uint8   [T, 320, 160, 3]   colour heightmap observed before step t's action
    height    float16 [T, 320, 160]      heights (m above the table) observed before the action
    p0        int32   [T, 2]             pick pixel (row u, column v)
    p1        int32   [T, 2]             place pixel (row u, column v)
    rot       int32   [T]                place rotation bin of workspace.PLACE_ROTATIONS (36)
    reward    float32 [T]                STP reward of step t
    progress  float32 [T]                task progress after step t
    seed      int64   []                 the episode's seed (equals meta["seeds"][i])

Every action is a pick&place (the oracle does not push). The episode's initial state is
``Env.reset`` with the reset key of ``hclm_jax.training.rollout.episode_keys([seed])``.

Writing is atomic at the directory level: ``write_dataset`` fills a hidden temporary directory
next to ``DIR`` (``meta.json`` last) and renames it to ``DIR`` only when complete, so a killed run
never leaves a ``DIR`` that opens as a dataset. A run killed mid-write (SIGKILL) leaves its
hidden ``.DIR.tmp-*`` (or ``.DIR.old-*``) sibling behind; the next ``write_dataset`` or
``open_dataset`` of ``DIR`` removes those of dead writers (``sweep_stale_temp``). An existing
``DIR`` is never replaced unless ``overwrite=True``. ``open_dataset`` checks the format name and version, the task, the listed
episode files, and each episode's keys, dtypes and shapes when it is read; every problem raises
``DatasetError`` naming the file.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os
import re
import shutil
import socket
import tempfile
import time
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from hclm_jax import workspace as ws
from hclm_jax.training import rollout, seeds as seeds_lib

FORMAT = "hclm-demos"
FORMAT_VERSION = 1
META_FILE = "meta.json"
EPISODES_DIR = "episodes"

# name -> (dtype, shape after the leading T); "seed" is a scalar.
EPISODE_FIELDS = {
    "rgb": (np.uint8, ws.IMAGE_SHAPE + (3,)),
    "height": (np.float16, ws.IMAGE_SHAPE),
    "p0": (np.int32, (2,)),
    "p1": (np.int32, (2,)),
    "rot": (np.int32, ()),
    "reward": (np.float32, ()),
    "progress": (np.float32, ()),
}


class DatasetError(Exception):
    """A demo dataset is missing, of the wrong format, version or task, or damaged."""


_WRITING: set[str] = set()  # names of the hidden siblings this process's write_dataset holds now


def _writer_tag() -> str:
    """``HOST-PID`` of this process, put into the names of ``write_dataset``'s hidden siblings."""
    host = re.sub(r"[^A-Za-z0-9._]", "_", socket.gethostname()) or "host"
    return f"{host}-{os.getpid()}"


def _pid_alive(pid: int) -> bool:
    """True if a process ``pid`` exists on this host (or may: no permission to signal it)."""
    if pid <= 0:
        return True  # not a real writer's pid: never treat as dead
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: exists, another user's
        return True
    return True


def sweep_stale_temp(path: str | os.PathLike) -> list[Path]:
    """Remove the hidden ``.NAME.tmp-*`` / ``.NAME.old-*`` siblings of dataset ``path`` that dead
    writers left (a SIGKILLed ``write_dataset``); return the removed paths. Best effort: never raises.

    ``write_dataset`` names them ``.NAME.tmp-HOST-PID-XXXXXXXX`` and ``.NAME.old-HOST-PID-NS``.
    One is stale, and removed, if HOST is this host and no process PID runs here (or PID is this
    process, which is not writing it: a PID reused after a container restart). A writer still
    running keeps its directory; siblings of other hosts or with other names are never touched.
    An ``.old-`` sibling holds the previous dataset; it is removed only while ``path`` itself is
    complete (has ``meta.json``), so a writer killed between its two renames never costs the last
    complete copy.
    """
    path = Path(path)
    host, _ = _writer_tag().rsplit("-", 1)
    tagged = re.compile(rf"^\.{re.escape(path.name)}\.(tmp|old)-{re.escape(host)}-(\d+)-[A-Za-z0-9_]+$")
    complete = (path / META_FILE).is_file()
    removed = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for d in entries:
        m = tagged.match(d.name)
        if m is None or d.name in _WRITING or (m.group(1) == "old" and not complete):
            continue  # not a dead writer's, this process is writing it, or the last complete copy
        pid = int(m.group(2))
        try:
            if (pid == os.getpid() or not _pid_alive(pid)) and d.is_dir() and not d.is_symlink():
                shutil.rmtree(d)
                removed.append(d)
        except OSError:
            continue
    return removed


def episode_file(i: int) -> str:
    """Relative path of episode ``i``'s file: ``episodes/000123.npz``."""
    return f"{EPISODES_DIR}/{i:06d}.npz"


# -- writing -------------------------------------------------------------------------------------

def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(dataclasses.asdict(x))
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    raise TypeError(f"task_config field of type {type(x).__name__} cannot be written as JSON: {x!r}")


def _episode_arrays(ep: Any) -> dict[str, np.ndarray]:
    """The file arrays of one episode (an ``EpisodeRecord`` or a mapping), checked and cast."""
    get = (lambda k: ep[k]) if isinstance(ep, Mapping) else (lambda k: getattr(ep, k))
    out = {}
    for name, (dtype, shape) in EPISODE_FIELDS.items():
        a = np.asarray(get(name))
        if name == "rgb" and a.dtype != np.uint8:
            raise ValueError(f"episode rgb must be uint8, got {a.dtype}")
        if np.issubdtype(dtype, np.integer) and not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"episode {name} must be integer, got {a.dtype}")
        out[name] = a.astype(dtype, copy=False)
    t = out["rgb"].shape[0] if out["rgb"].ndim else -1
    for name, (dtype, shape) in EPISODE_FIELDS.items():
        if out[name].shape != (t,) + shape:
            raise ValueError(f"episode {name} has shape {out[name].shape}, expected {(t,) + shape}")
    if t < 1:
        raise ValueError("an episode must have at least one step")
    out["seed"] = np.asarray(int(get("seed")), np.int64)
    return out


def write_dataset(path: str | os.PathLike, task_name: str, task_config: Any,
                  episodes: Iterable[Any], overwrite: bool = False, compress: bool = True) -> Path:
    """Write a demo dataset (format above) to directory ``path``; return its path.

    Args:
      path: the dataset directory; it must not exist (or be an empty directory) unless
        ``overwrite``.
      task_name: registry name of the task.
      task_config: the task's config (a dataclass, a dict or None); stored as JSON.
      episodes: ``rollout.EpisodeRecord``s or mappings with the episode fields and ``seed``;
        they must all be successful episodes (the dataset says ``success_only``).
      overwrite: replace an existing ``path`` (only after the new dataset is complete).
      compress: ``np.savez_compressed`` instead of ``np.savez`` (same reader).
    Raises:
      FileExistsError: ``path`` exists, is not empty and ``overwrite`` is False.
    """
    path = Path(path)
    if path.exists() and not overwrite and (not path.is_dir() or any(path.iterdir())):
        raise FileExistsError(
            f"{path} already exists; refusing to overwrite it (pass overwrite=True / --overwrite "
            "to replace it)"
        )
    config_json = _jsonable(task_config)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_temp(path)
    tag = _writer_tag()
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-{tag}-", dir=path.parent))
    _WRITING.add(tmp.name)
    old = None
    try:
        (tmp / EPISODES_DIR).mkdir()
        save = np.savez_compressed if compress else np.savez
        seeds = []
        for i, ep in enumerate(episodes):
            if not isinstance(ep, Mapping) and hasattr(ep, "success") and not ep.success:
                raise ValueError(f"episode {i} (seed {ep.seed}) was not successful; demos are success-only")
            arrays = _episode_arrays(ep)
            seeds.append(int(arrays["seed"]))
            with open(tmp / episode_file(i), "wb") as f:
                save(f, **arrays)
        meta = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "task": task_name,
            "task_config": config_json, "n_episodes": len(seeds), "seeds": seeds,
            "created_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "image_shape": list(ws.IMAGE_SHAPE), "success_only": True,
        }
        with open(tmp / META_FILE, "w") as f:
            json.dump(meta, f, indent=1)
        if path.exists():
            old = path.parent / f".{path.name}.old-{tag}-{time.monotonic_ns()}"
            _WRITING.add(old.name)
            path.rename(old)
        tmp.rename(path)
        if old is not None:
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        _WRITING.discard(tmp.name)
        if old is not None:
            _WRITING.discard(old.name)
    sweep_stale_temp(path)  # path is complete now: stale .old- siblings may go too
    return path


# -- reading -------------------------------------------------------------------------------------

class DemoDataset:
    """A demo dataset opened by ``open_dataset``; episodes are read (and checked) on demand.

    Attributes:
      path: the dataset directory.
      meta: the parsed ``meta.json``.
    """

    def __init__(self, path: Path, meta: dict):
        self.path = path
        self.meta = meta

    def __len__(self) -> int:
        return int(self.meta["n_episodes"])

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def seeds(self) -> np.ndarray:
        return np.asarray(self.meta["seeds"], np.int64)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """Episode ``i``'s arrays (the file fields, see the module docstring)."""
        if not 0 <= i < len(self):
            raise IndexError(f"episode {i} out of range: the dataset has {len(self)}")
        f = self.path / episode_file(i)
        try:
            with np.load(f, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise DatasetError(f"{f}: episode file is missing") from None
        except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError, zlib.error) as e:
            raise DatasetError(f"{f}: corrupt or truncated episode file ({type(e).__name__}: {e})") from None
        _check_episode(f, data, int(self.meta["seeds"][i]))
        return data

    def episodes(self):
        """Iterate over all episodes in order."""
        for i in range(len(self)):
            yield self.episode(i)

    def transitions(self) -> dict[str, np.ndarray]:
        """All steps of all episodes stacked (M = total steps).

        Returns rgb uint8 [M, 320, 160, 3], height float16 [M, 320, 160], p0/p1 int32 [M, 2],
        rot int32 [M], reward/progress float32 [M], episode int32 [M] (episode index), step int32
        [M] (step within its episode).
        """
        parts = {k: [] for k in (*EPISODE_FIELDS, "episode", "step")}
        for i, ep in enumerate(self.episodes()):
            t = ep["rgb"].shape[0]
            for k in EPISODE_FIELDS:
                parts[k].append(ep[k])
            parts["episode"].append(np.full(t, i, np.int32))
            parts["step"].append(np.arange(t, dtype=np.int32))
        if not len(self):
            return {k: np.zeros((0,) + shape, dtype) for k, (dtype, shape) in
                    {**EPISODE_FIELDS, "episode": (np.int32, ()), "step": (np.int32, ())}.items()}
        return {k: np.concatenate(v) for k, v in parts.items()}


def _check_episode(f: Path, data: dict, seed: int) -> None:
    missing = [k for k in (*EPISODE_FIELDS, "seed") if k not in data]
    if missing:
        raise DatasetError(f"{f}: episode file lacks arrays {missing}")
    t = data["rgb"].shape[0] if data["rgb"].ndim else -1
    for name, (dtype, shape) in EPISODE_FIELDS.items():
        a = data[name]
        if a.dtype != np.dtype(dtype) or a.shape != (t,) + shape:
            raise DatasetError(
                f"{f}: {name} is {a.dtype} {list(a.shape)}, expected {np.dtype(dtype)} {[t, *shape]}"
            )
    s = data["seed"]
    if s.dtype != np.int64 or s.shape != ():
        raise DatasetError(f"{f}: seed is {s.dtype} {list(s.shape)}, expected int64 []")
    if int(s) != seed:
        raise DatasetError(f"{f}: seed {int(s)} differs from meta.json's {seed}")


def open_dataset(path: str | os.PathLike, expect_task: str | None = None) -> DemoDataset:
    """Open and check a demo dataset (format above).

    Raises:
      DatasetError: missing directory or ``meta.json``; unreadable meta; wrong format name;
        another format version (the message names the expected one); task differs from
        ``expect_task``; wrong image shape; missing episode files.
    """
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: no such dataset directory")
    sweep_stale_temp(path)  # a killed earlier write (e.g. --overwrite) left its temp dir
    mf = path / META_FILE
    if not mf.is_file():
        raise DatasetError(f"{mf}: missing; {path} is not a complete {FORMAT} dataset")
    try:
        meta = json.loads(mf.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{mf}: unreadable ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise DatasetError(f"{mf}: format is {got!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{mf}: format_version is {meta.get('format_version')!r}, but this code reads "
            f"version {FORMAT_VERSION} (expected version {FORMAT_VERSION})"
        )
    for k in ("task", "n_episodes", "seeds", "image_shape"):
        if k not in meta:
            raise DatasetError(f"{mf}: lacks the field {k!r}")
    if expect_task is not None and meta["task"] != expect_task:
        raise DatasetError(f"{mf}: dataset is of task {meta['task']!r}, expected {expect_task!r}")
    if list(meta["image_shape"]) != list(ws.IMAGE_SHAPE):
        raise DatasetError(f"{mf}: image_shape is {meta['image_shape']}, expected {list(ws.IMAGE_SHAPE)}")
    n = meta["n_episodes"]
    if not isinstance(n, int) or n < 0 or len(meta["seeds"]) != n:
        raise DatasetError(f"{mf}: n_episodes {n!r} does not match {len(meta['seeds'])} seeds")
    missing = [episode_file(i) for i in range(n) if not (path / episode_file(i)).is_file()]
    if missing:
        raise DatasetError(f"{path}: {len(missing)} episode files are missing, first {missing[0]}")
    return DemoDataset(path, meta)


# -- collection ----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class CollectResult:
    """Outcome of ``collect_demos``.

    Attributes:
      episodes: the successful episodes kept (in seed order; at most ``n_episodes``).
      attempts: episodes run.
      successes: successful episodes among them (may exceed ``len(episodes)`` in the last batch).
      complete: ``len(episodes)`` reached ``n_episodes`` within ``max_attempts``.
      wall_s: seconds, compilation included.
      env_steps: executed env steps.
    """

    episodes: list
    attempts: int
    successes: int
    complete: bool
    wall_s: float
    env_steps: int

    @property
    def success_rate(self) -> float:
        return self.successes / self.attempts if self.attempts else float("nan")


def collect_demos(env, n_episodes: int, batch_size: int, seed_start: int = 0,
                  max_attempts: int | None = None, progress_bar: bool = False,
                  max_steps: int | None = None) -> CollectResult:
    """Run oracle episodes on train seeds until ``n_episodes`` succeeded or ``max_attempts`` ran.

    Seeds are ``seeds.train_seeds(max_attempts, start=seed_start)``, run ``batch_size`` at a time
    in order; only successful episodes are kept, the first ``n_episodes`` of them in seed order.
    ``max_attempts`` defaults to ``default_max_attempts(n_episodes, batch_size)``.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    max_attempts = default_max_attempts(n_episodes, batch_size) if max_attempts is None else int(max_attempts)
    if max_attempts < n_episodes:
        raise ValueError(f"max_attempts ({max_attempts}) must be >= n_episodes ({n_episodes})")
    all_seeds = seeds_lib.train_seeds(max_attempts, start=seed_start)
    kept, attempts, successes, env_steps = [], 0, 0, 0
    t0 = time.perf_counter()
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes, desc="demos", unit="demo")
    try:
        for lo in range(0, max_attempts, batch_size):
            if len(kept) >= n_episodes:
                break
            res = rollout.run_oracle_episodes(env, all_seeds[lo:lo + batch_size], batch_size,
                                              record=True, max_steps=max_steps)
            attempts += len(res.seeds)
            successes += int(res.success.sum())
            env_steps += res.env_steps
            new = [ep for ep in res.episodes if ep.success][: n_episodes - len(kept)]
            kept.extend(new)
            if bar is not None:
                bar.update(len(new))
                bar.set_postfix(attempts=attempts, oracle_success=f"{successes / attempts:.0%}")
    finally:
        if bar is not None:
            bar.close()
    return CollectResult(episodes=kept, attempts=attempts, successes=successes,
                         complete=len(kept) >= n_episodes, wall_s=time.perf_counter() - t0,
                         env_steps=env_steps)


def default_max_attempts(n_episodes: int, batch_size: int) -> int:
    """Default cap on oracle episodes: 2 N + one batch (Ravens' weakest oracle succeeds ~90 %)."""
    return 2 * n_episodes + batch_size
