"""Killed and resumed runs (issue 15 item 5): a run stopped at any moment resumes with
``--resume`` to the numbers of the unbroken run.

- Checkpoint writes killed at each of their moments (inside orbax's write, before
  ``meta.json``, while pruning) leave a directory whose latest complete step restores and whose
  killed step is saved again. A first SIGTERM (inside a save, or a garbage-collector callback)
  only requests a stop, raised at the loops' next ``interrupts.check()``; a second stops at once.
- ``metrics.rewind`` drops what a resumed run writes again (records after its checkpoint, the
  test's records, a torn last line).
- End to end, as a user runs it (subprocesses of ``python -m experiments.train``, ``small``
  preset, tiny budgets): a BC run is killed by SIGKILL after a record past its first checkpoint,
  or stopped by SIGTERM after that checkpoint (it prints the command that continues it, which is
  then run as printed), and resumed. Unmarked: the Transporter on one synthetic demo without
  validation or test episodes (no env compiles). ``slow``: the two-stream net on a collected
  oracle demo with validation and test, and an HCLM run (scripted oracle option,
  cluttered-block-insertion, 2 epochs) killed by each signal after epoch 1. Each resumed run
  continues from the newest complete checkpoint on disk (so it loses at most one checkpoint
  interval) and ends with the unbroken run's results.json, metrics.jsonl records, checkpoint
  steps and final weights, timings aside, and leaves no temporary files. The in-process HCLM
  counterpart, which needs no cold compile of its own, is
  ``tests/test_hrl_train.py::test_a_stopped_run_resumes_to_the_unbroken_run``.

Costs on the 2-core CPU beside another job: the unmarked file about 3 minutes (the quick BC
reference run 1.5, each kill and resume half a minute); ``slow``: the full BC reference run 6.5
minutes and the cluttered HCLM one 7 (cold MJX compiles), their kills and resumes 1 to 1.5
minutes each. The unbroken reference runs are module fixtures shared by the variants. The
subprocesses share a persistent compilation cache: the suite's own with ``HCLM_TEST_CACHE=1``,
else one of this module in a temporary directory, so the reference runs' compiles serve the
killed and resumed runs (which still trace their programs: about a minute per BC process with
env episodes).
"""
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from hclm_jax import runtime
from hclm_jax.training import checkpoints, interrupts, metrics
from hclm_jax.training.checkpoints import CheckpointManager

ROOT = Path(__file__).parents[1]
RUN_LIMIT_S = 900  # hang guard of one subprocess (the runs here take one to four minutes)

# BC: chunks of 2 updates (records at steps 2, 4, 6, 8), a checkpoint every 4. The quick runs
# (unmarked) train the Transporter on a synthetic demo and run no episode, so they compile no
# env; the full ones (slow) collect an oracle demo, validate and test.
BC_QUICK_ARGS = ["--task", "block-insertion", "--method", "transporter", "--preset", "small",
                 "--demos", "1", "--steps", "8", "--eval-every", "4", "--batch-size", "1",
                 "--eval-episodes", "0", "--test-episodes", "0", "--no-progress"]
BC_ARGS = ["--task", "block-insertion", "--method", "two-stream", "--preset", "small",
           "--demos", "1", "--steps", "8", "--eval-every", "4", "--batch-size", "1",
           "--eval-episodes", "1", "--test-episodes", "1", "--rollout-batch-size", "1",
           "--no-progress"]
BC_FIRST_CHECKPOINT = 4
# HCLM: 2 epochs of 1 episode on the preset's 2 worlds, so the world still in its episode at the
# end of epoch 1 carries over; a checkpoint after each epoch.
HCLM_ARGS = ["--task", "cluttered-block-insertion", "--preset", "small", "--options", "oracle",
             "--epochs", "2", "--eval-episodes", "2", "--test-episodes", "2",
             "--set", "train.hrl.episodes_per_epoch=1", "--no-progress"]

# Fields that measure time (or say whether the run was resumed), left out of the comparisons.
TIMING_SUFFIXES = ("wall_s", "wall_time", "_per_s")
RESULTS_UNCOMPARED = ("wall_time_s", "command_wall_time_s", "run_wall_time_s",
                      "train_wall_time_s", "timings", "resumed_from_step", "resumed_from_epoch")


# -- checkpoint writes killed at each moment --------------------------------------------------

CHILD = r"""
import os, signal, sys
import jax.numpy as jnp
from hclm_jax.training import checkpoints

point, root = sys.argv[1], sys.argv[2]
mgr = checkpoints.CheckpointManager(root, {"a": 1}, keep_latest=1)
mgr.save(1, {"w": jnp.arange(3.0)}, {"eval/success_rate": 0.0})
die = lambda *args, **kwargs: os.kill(os.getpid(), signal.SIGKILL)
if point == "orbax":  # orbax has started writing step 2 (in the background), not finished
    import pathlib, time
    save = mgr._checkpointer.save

    def started_then_die(*args, **kwargs):
        save(*args, **kwargs)
        # orbax creates the step's directory in its background thread: wait for it (on a loaded
        # machine the kill could otherwise come first and leave no remnant to test)
        step_dir, t0 = pathlib.Path(root) / "step_00000002", time.monotonic()
        while not step_dir.exists() and time.monotonic() - t0 < 60:
            time.sleep(0.01)
        die()

    mgr._checkpointer.save = started_then_die
elif point == "meta":  # orbax has finished, the commit marker is not written
    write_json = checkpoints.write_json
    checkpoints.write_json = lambda p, o: die() if p.name == "meta.json" else write_json(p, o)
elif point == "prune":  # step 2 is complete; step 1 (worse, older) is being removed
    checkpoints.shutil.rmtree = die
mgr.save(2, {"w": jnp.arange(3.0) + 10}, {"eval/success_rate": 1.0})
"""


@pytest.mark.parametrize("point", ["orbax", "meta", "prune"])
def test_a_save_killed_at_any_moment_leaves_a_resumable_directory(point, tmp_path):
    root = tmp_path / "ck"
    out = subprocess.run([sys.executable, "-c", CHILD, point, str(root)], capture_output=True,
                         text=True, timeout=RUN_LIMIT_S, cwd=ROOT)
    assert out.returncode == -signal.SIGKILL, out.stderr[-2000:]
    tree = {"w": jnp.zeros(3)}
    mgr = CheckpointManager(root, {"a": 1}, keep_latest=1)
    if point == "prune":
        assert not (root / "step_00000001" / "meta.json").exists()  # half-removed: incomplete
        assert mgr.steps() == [2]
        np.testing.assert_array_equal(mgr.restore(tree)[0]["w"], np.arange(3.0) + 10)
        mgr.save(3, {"w": jnp.arange(3.0) + 20}, {"eval/success_rate": 1.0})
        assert sorted(p.name for p in root.glob("step_*")) == ["step_00000002", "step_00000003"]
        return
    assert (root / "step_00000002").exists() and mgr.steps() == [1]
    restored, meta = mgr.restore(tree)
    assert meta["step"] == 1
    np.testing.assert_array_equal(restored["w"], np.arange(3.0))
    # The resumed run redoes step 2: its save replaces the remnant.
    mgr.save(2, {"w": jnp.arange(3.0) + 30}, {"eval/success_rate": 1.0})
    assert mgr.steps() == [2]
    np.testing.assert_array_equal(mgr.restore(tree, 2)[0]["w"], np.arange(3.0) + 30)
    assert sorted(p.name for p in root.glob("step_*")) == ["step_00000002"]
    with pytest.raises(checkpoints.CheckpointError, match="already exists"):  # complete: kept
        mgr.save(2, tree)


def test_sigterm_is_a_request_for_the_next_check_and_a_second_one_stops_at_once(tmp_path):
    """The first SIGTERM (during a checkpoint save here) lets the save finish and raises at the
    loops' next ``check()``; a second one raises at once."""
    mgr = CheckpointManager(tmp_path / "ck", {"a": 1})
    wait = mgr._checkpointer.wait_until_finished
    sent = []

    def terminated_while_writing():  # orbax waits at the start of a save too: signal once
        if not sent:
            sent.append(signal.raise_signal(signal.SIGTERM))
        wait()

    mgr._checkpointer.wait_until_finished = terminated_while_writing
    previous = signal.getsignal(signal.SIGTERM)
    with interrupts.stop_on_signals():
        mgr.save(1, {"w": jnp.arange(3.0)})
        assert mgr.steps() == [1]  # complete
        with pytest.raises(interrupts.Stopped) as stopped:
            interrupts.check()
        assert stopped.value.signum == signal.SIGTERM
        with pytest.raises(interrupts.Stopped, match="SIGTERM"):
            signal.raise_signal(signal.SIGTERM)  # the second: at once
    assert signal.getsignal(signal.SIGTERM) is previous  # the handler is gone again
    interrupts.check()  # and the request with it


def test_a_sigterm_during_a_garbage_collector_callback_is_not_lost(monkeypatch):
    """Python runs the handler wherever the main thread is; an exception raised inside a
    garbage-collector callback (JAX has one) is printed and dropped, and a BC run stopped so
    went on to its end. The handler only records the first signal, for ``check()``."""
    import gc

    def collecting(phase, info):
        if phase == "start":
            signal.raise_signal(signal.SIGTERM)

    dropped = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: dropped.append(u.exc_type))
    with interrupts.stop_on_signals():
        interrupts.check()  # nothing received: no raise
        gc.callbacks.append(collecting)
        try:
            gc.collect()
        finally:
            gc.callbacks.remove(collecting)
        assert dropped == []
        with pytest.raises(interrupts.Stopped, match="SIGTERM"):
            interrupts.check()


def test_rewind_drops_what_the_resumed_run_writes_again(tmp_path):
    w = metrics.MetricsWriter(tmp_path)
    for step in (2, 4, 6):
        w.write(step, {"train/loss": float(step)})
    w.write(6, {"test/success_rate": 0.5})
    with open(tmp_path / metrics.METRICS_FILE, "a") as f:
        f.write('{"step": 8, "train/lo')  # a write cut short by the kill
    assert metrics.rewind(tmp_path, 4) == 3
    assert [r["step"] for r in metrics.read_metrics(tmp_path)] == [2, 4]
    assert metrics.rewind(tmp_path, 4) == 0
    assert metrics.rewind(tmp_path, 0) == 2 and metrics.read_metrics(tmp_path) == []


# -- end to end: python -m experiments.train, killed and resumed ------------------------------

@pytest.fixture(scope="module")
def cli_env(tmp_path_factory):
    """Environment of the subprocesses: a compilation cache shared between them."""
    env = dict(os.environ)
    if os.environ.get("HCLM_TEST_CACHE") == "1":
        env["HCLM_JAX_CACHE"] = str(runtime.default_cache_dir())
    else:
        env["HCLM_JAX_CACHE"] = str(tmp_path_factory.mktemp("jax-cache"))
    return env


@pytest.fixture(scope="module")
def synthetic_demos(tmp_path_factory):
    """``--data-dir`` of the cheap BC runs: one synthetic one-step demo of block-insertion
    (random images, a pick and a place pixel), written as ``demos.write_dataset`` writes
    collected ones, so no oracle episode (and no env) is compiled; what the runs learn does not
    matter here."""
    from hclm_jax import workspace
    from hclm_jax.training import demos, seeds

    root = tmp_path_factory.mktemp("synthetic-demos")
    rng = np.random.default_rng(0)
    h, w = workspace.IMAGE_SHAPE
    episode = {"rgb": rng.integers(0, 256, (1, h, w, 3), np.uint8),
               "height": rng.uniform(0, 0.05, (1, h, w)).astype(np.float16),
               "p0": np.array([[h // 3, w // 2]], np.int32),
               "p1": np.array([[2 * h // 3, w // 2]], np.int32), "rot": np.zeros(1, np.int32),
               "reward": np.ones(1, np.float32), "progress": np.ones(1, np.float32),
               "seed": np.int64(seeds.train_seeds(1)[0])}
    demos.write_dataset(root / "block-insertion-1", "block-insertion", None, [episode])
    return root


@pytest.fixture(scope="module")
def collected_demos(tmp_path_factory):
    """``--data-dir`` of the full BC runs: the reference run collects its one oracle demo."""
    return tmp_path_factory.mktemp("demos")


def _command(args, run_dir, data_dir=None):
    extra = [] if data_dir is None else ["--data-dir", str(data_dir)]
    return [sys.executable, "-m", "experiments.train", *args, "--run-dir", str(run_dir), *extra]


def _start(cmd, env, log: Path):
    """A run in the background, stdout and stderr into ``log`` files (not pipes, which fill)."""
    out, err = open(log.with_suffix(".out"), "w"), open(log.with_suffix(".err"), "w")
    return subprocess.Popen(cmd, stdout=out, stderr=err, env=env, cwd=ROOT), log


def _finish(proc, log: Path):
    """(returncode, stderr) of a started run, waiting for its end."""
    try:
        rc = proc.wait(timeout=RUN_LIMIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return rc, log.with_suffix(".err").read_text()


def _run(cmd, env, log: Path) -> str:
    rc, err = _finish(*_start(cmd, env, log))
    assert rc == 0, err[-4000:]
    return err


def _kill_when(cmd, env, log: Path, ready, sig) -> tuple[int, str]:
    """Start a run, send ``sig`` as soon as ``ready()`` holds (polled), wait for its end."""
    proc, log = _start(cmd, env, log)
    deadline = time.monotonic() + RUN_LIMIT_S
    while not ready():
        assert proc.poll() is None, ("the run ended before it could be killed: "
                                     + log.with_suffix(".err").read_text()[-4000:])
        assert time.monotonic() < deadline, "the run never reached the kill point"
        time.sleep(0.05)
    proc.send_signal(sig)
    return _finish(proc, log)


def _complete_steps(run_dir: Path) -> list[int]:
    root = run_dir / "checkpoints"
    return sorted(int(p.parent.name[len(checkpoints.STEP_PREFIX):])
                  for p in root.glob(f"{checkpoints.STEP_PREFIX}*/{checkpoints.META_FILE}"))


def _record_steps(run_dir: Path) -> list[int]:
    path = run_dir / metrics.METRICS_FILE
    if not path.exists():
        return []
    steps = []
    for line in path.read_text().splitlines():
        try:
            steps.append(json.loads(line)["step"])
        except ValueError:  # a line being written
            pass
    return steps


def _untimed(record: dict) -> dict:
    return {k: v for k, v in record.items() if not k.endswith(TIMING_SUFFIXES)}


def _results(run_dir: Path) -> dict:
    return json.loads((run_dir / "results.json").read_text())


def _final_weights(run_dir: Path):
    """The newest checkpoint's state, as saved (NumPy leaves, no target needed)."""
    step = _complete_steps(run_dir)[-1]
    path = run_dir / "checkpoints" / f"{checkpoints.STEP_PREFIX}{step:08d}" / checkpoints.STATE_DIR
    return ocp.StandardCheckpointer().restore(path.absolute())


def _leftovers(run_dir: Path) -> list[str]:
    """Temporary files, orbax temporary directories and incomplete step directories."""
    out = [str(p) for p in run_dir.rglob("*")
           if p.name.endswith(".tmp") or "orbax-checkpoint-tmp" in p.name]
    out += [str(p) for p in (run_dir / "checkpoints").glob(f"{checkpoints.STEP_PREFIX}*")
            if not (p / checkpoints.META_FILE).exists()]
    return out


def _assert_same_run(resumed: Path, reference: Path):
    """The resumed run ended as the unbroken one: results, records and weights. (As JSON text:
    a run without test episodes has NaN rates, and NaN != NaN.)"""
    got, want = _results(resumed), _results(reference)
    for k in RESULTS_UNCOMPARED:
        got.pop(k, None), want.pop(k, None)
    assert json.dumps(got, sort_keys=True) == json.dumps(want, sort_keys=True)
    got_records = [_untimed(r) for r in metrics.read_metrics(resumed)]
    want_records = [_untimed(r) for r in metrics.read_metrics(reference)]
    assert [r["step"] for r in got_records] == [r["step"] for r in want_records]  # none repeated
    assert got_records == want_records
    assert _complete_steps(resumed) == _complete_steps(reference)
    jax.tree_util.tree_map(np.testing.assert_array_equal, _final_weights(resumed),
                           _final_weights(reference))
    assert _leftovers(resumed) == []


def _resume_command(stderr: str, signal_name: str) -> list[str]:
    """The command that the stopped run's last line says continues it (python as this one)."""
    line = [x for x in stderr.splitlines() if x.startswith(f"stopped by {signal_name}:")]
    assert line, stderr[-4000:]
    command = shlex.split(line[-1].split("continue with: ", 1)[1])
    assert command[:3] == ["python", "-m", "experiments.train"] and "--resume" in command
    return [sys.executable, *command[1:]]


def _kill_and_resume(args, reference, run_dir, env, data_dir, sig, unit, first, ready=None):
    """Kill a run with ``sig`` once ``ready()`` holds (default: its first checkpoint is
    complete), check what it left, resume it as its message (after SIGKILL: as the user) says,
    and check the resumed run against ``reference``."""
    cmd = _command(args, run_dir, data_dir)
    ready = ready or (lambda: bool(_complete_steps(run_dir)))
    rc, err = _kill_when(cmd, env, run_dir.with_name(run_dir.name + "-killed"), ready, sig)
    assert not (run_dir / "results.json").exists()
    on_disk = _complete_steps(run_dir)
    assert on_disk and on_disk[-1] == first  # killed mid-training, after its first checkpoint
    if sig == signal.SIGTERM:
        assert rc == 128 + signal.SIGTERM, err[-4000:]
        assert (f"the last complete checkpoint of {run_dir} is {unit} {first}" in err
                and "Traceback" not in err), err[-4000:]
        assert _leftovers(run_dir) == []
        resume = _resume_command(err, "SIGTERM")
        assert resume[1:] == cmd[1:] + ["--resume"]
    else:
        assert rc == -signal.SIGKILL, err[-4000:]
        resume = cmd + ["--resume"]
    _run(resume, env, run_dir.with_name(run_dir.name + "-resumed"))
    # It continued from the newest complete checkpoint on disk: at most one interval lost.
    assert _results(run_dir)[f"resumed_from_{unit}"] == on_disk[-1]
    _assert_same_run(run_dir, reference)


def _reference(tmp_path_factory, name, args, env, data_dir, steps, unit):
    run_dir = tmp_path_factory.mktemp(name) / "unbroken"
    _run(_command(args, run_dir, data_dir), env, run_dir.with_name("unbroken-log"))
    assert _complete_steps(run_dir) == steps
    assert _results(run_dir)[f"resumed_from_{unit}"] is None
    return run_dir


@pytest.fixture(scope="module")
def bc_quick_reference(tmp_path_factory, cli_env, synthetic_demos):
    # Without validation no step is better than the latest: step 4 is pruned.
    return _reference(tmp_path_factory, "bc-quick", BC_QUICK_ARGS, cli_env, synthetic_demos,
                      [8], "step")


@pytest.fixture(scope="module")
def bc_reference(tmp_path_factory, cli_env, collected_demos):
    return _reference(tmp_path_factory, "bc", BC_ARGS, cli_env, collected_demos,
                      [BC_FIRST_CHECKPOINT, 8], "step")


@pytest.fixture(scope="module")
def hclm_reference(tmp_path_factory, cli_env):
    return _reference(tmp_path_factory, "hclm", HCLM_ARGS, cli_env, None, [1, 2], "epoch")


def _bc_kill_point(run_dir: Path, sig):
    """SIGKILL once a record past the first checkpoint is on disk (the resumed run writes it
    again, so the rewind must drop it); SIGTERM once the first checkpoint is complete."""
    if sig == signal.SIGKILL:
        return lambda: 6 in _record_steps(run_dir)
    return None


# SIGTERM under ``slow`` (CI time, session 24): the fast suite's SIGTERM checks are the two tests
# of the interrupt handler above.
@pytest.mark.parametrize("sig", [signal.SIGKILL,
                                 pytest.param(signal.SIGTERM, marks=pytest.mark.slow)],
                         ids=["SIGKILL", "SIGTERM"])
def test_bc_run_killed_resumes_to_the_unbroken_run(sig, bc_quick_reference, cli_env,
                                                   synthetic_demos, tmp_path):
    run_dir = tmp_path / "bc"
    _kill_and_resume(BC_QUICK_ARGS, bc_quick_reference, run_dir, cli_env, synthetic_demos, sig,
                     "step", BC_FIRST_CHECKPOINT, _bc_kill_point(run_dir, sig))
    assert _results(run_dir)["steps_done"] == 8


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_bc_run_with_validation_and_test_killed_resumes_to_the_unbroken_results(
        sig, bc_reference, cli_env, collected_demos, tmp_path):
    run_dir = tmp_path / "bc"
    _kill_and_resume(BC_ARGS, bc_reference, run_dir, cli_env, collected_demos, sig, "step",
                     BC_FIRST_CHECKPOINT, _bc_kill_point(run_dir, sig))
    assert _results(run_dir)["test_episodes"] == 1


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_hclm_run_killed_resumes_to_the_unbroken_results(sig, hclm_reference, cli_env, tmp_path):
    run_dir = tmp_path / "hclm"
    _kill_and_resume(HCLM_ARGS, hclm_reference, run_dir, cli_env, None, sig, "epoch", 1)
    # The newest checkpoint carried the replay and the worlds; the older one no longer does.
    assert (run_dir / "checkpoints" / "step_00000002" / checkpoints.RESUME_DIR).is_dir()
    assert not (run_dir / "checkpoints" / "step_00000001" / checkpoints.RESUME_DIR).exists()
