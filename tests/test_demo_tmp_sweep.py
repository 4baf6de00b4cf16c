"""Stale hidden temp dirs of a SIGKILLed demo write are swept (issue 15); no MJX, no compile."""
import os
import subprocess
import sys

import numpy as np
import pytest

from hclm_jax import workspace as ws
from hclm_jax.training import demos


def _dead_pid() -> int:
    """The PID of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _tag(pid: int) -> str:
    return demos._writer_tag().rsplit("-", 1)[0] + f"-{pid}"


def _fake(parent, name: str):
    d = parent / name
    (d / demos.EPISODES_DIR).mkdir(parents=True)
    (d / demos.EPISODES_DIR / "000000.npz").write_bytes(b"partial")
    return d


def _episode(seed: int) -> dict:
    t = 1
    return {"rgb": np.zeros((t,) + ws.IMAGE_SHAPE + (3,), np.uint8),
            "height": np.zeros((t,) + ws.IMAGE_SHAPE, np.float16),
            "p0": np.zeros((t, 2), np.int32), "p1": np.zeros((t, 2), np.int32),
            "rot": np.zeros((t,), np.int32), "reward": np.ones((t,), np.float32),
            "progress": np.ones((t,), np.float32), "seed": np.int64(seed)}


def test_sweep_removes_dead_writers_keeps_live_ones(tmp_path):
    dead, live = _dead_pid(), os.getppid()  # the parent (pytest's shell / runner) is alive
    stale_tmp = _fake(tmp_path, f".ds.tmp-{_tag(dead)}-abc123_x")
    live_tmp = _fake(tmp_path, f".ds.tmp-{_tag(live)}-def456yz")
    other_host = _fake(tmp_path, f".ds.tmp-some.other.host-{dead}-ghi789ab")
    untagged = _fake(tmp_path, ".ds.tmp-q1w2e3r4")  # no writer in the name: never touched
    other_dataset = _fake(tmp_path, f".dsx.tmp-{_tag(dead)}-abc123_x")  # not ds's sibling
    dead_old = _fake(tmp_path, f".ds.old-{_tag(dead)}-123456789")

    # ds does not exist yet: the dead writer's .old- sibling may be the last complete copy
    removed = demos.sweep_stale_temp(tmp_path / "ds")
    assert removed == [stale_tmp]
    for d in (live_tmp, other_host, untagged, other_dataset, dead_old):
        assert d.is_dir(), d

    # a complete write of ds sweeps again; now the dead .old- goes too, live ones stay
    out = demos.write_dataset(tmp_path / "ds", "block-insertion", None, [_episode(3)])
    assert not dead_old.exists()
    for d in (live_tmp, other_host, untagged, other_dataset):
        assert d.is_dir(), d
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".ds."))
    assert leftovers == sorted(d.name for d in (live_tmp, other_host, untagged))
    ds = demos.open_dataset(out, expect_task="block-insertion")
    assert len(ds) == 1 and int(ds.seeds[0]) == 3


def test_open_dataset_sweeps_and_own_pid_counts_as_dead(tmp_path):
    out = demos.write_dataset(tmp_path / "ds", "block-insertion", None, [_episode(0)])
    # a dir tagged with this very PID that this process is not writing: a PID reused after a
    # restart (e.g. a fresh container), so the writer that made it is gone
    own = _fake(tmp_path, f".ds.tmp-{_tag(os.getpid())}-aaaaaaaa")
    dead = _fake(tmp_path, f".ds.old-{_tag(_dead_pid())}-42")
    demos.open_dataset(out)
    assert not own.exists() and not dead.exists()


def test_killed_write_leaves_only_a_sweepable_dir(tmp_path):
    """A write interrupted mid-way leaves its temp dir (as SIGKILL would); the next one sweeps it."""
    # simulate SIGKILL: a child that starts write_dataset and is killed while it waits
    child = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\n"
         "from hclm_jax.training import demos\n"
         "def eps():\n"
         "    print('writing', flush=True); time.sleep(600); yield None\n"
         f"demos.write_dataset({str(tmp_path / 'ds')!r}, 'block-insertion', None, eps())\n"],
        stdout=subprocess.PIPE, text=True,
        env={**os.environ, "JAX_PLATFORMS": "cpu"})
    try:
        assert child.stdout.readline().strip() == "writing"
        left = [p for p in tmp_path.iterdir() if p.name.startswith(".ds.tmp-")]
        assert len(left) == 1 and str(child.pid) in left[0].name
        assert demos.sweep_stale_temp(tmp_path / "ds") == []  # its writer is alive: kept
        child.kill()
        child.wait()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert left[0].is_dir()  # SIGKILL: nothing cleaned up
    demos.write_dataset(tmp_path / "ds", "block-insertion", None, [_episode(1)])
    assert not left[0].exists()
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
