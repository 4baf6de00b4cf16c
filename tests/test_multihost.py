"""Two processes (``jax.distributed``, CPU collectives over gloo) give the numbers of one process.

``SCRIPT`` runs once alone (no distributed variables: one process, one device) and once as two
processes on localhost started with ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` /
``JAX_PROCESS_ID`` (one CPU device each, so the world mesh spans both processes). Each run
splits a small batch over the mesh, sums across it, runs three BC updates of a tiny Transporter
with the samples split over the processes, runs the episodes of a toy env through
``rollout.run_episodes`` (the loop of every evaluation) with the worlds split over the
processes, and saves and restores a checkpoint and a metrics record in a shared directory.
"""
import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
TESTS = str(Path(__file__).resolve().parent)  # for the script's ``import tiny_bc``

SCRIPT = textwrap.dedent('''
    import json, sys
    from pathlib import Path
    from hclm_jax import sharding
    initialized = sharding.maybe_initialize_distributed()
    import jax, jax.numpy as jnp, numpy as np
    from hclm_jax.training import bc_update, checkpoints, metrics
    from typing import NamedTuple


    class ToyState(NamedTuple):  # what rollout.run_episodes reads of a world
        x: jax.Array
        steps: jax.Array
        done: jax.Array
        success: jax.Array
        progress: jax.Array
        info: dict


    class ToyEnv:
        """A world of one number x: each step adds the action to progress; success at 1, the
        episode ends there or after 3 steps."""
        class task:
            max_steps = 4

        def reset(self, key):
            z = jnp.zeros((), jnp.int32)
            return ToyState(jax.random.uniform(key), z, z > 0, z > 0, jnp.zeros(()), {})

        def step(self, s, a):
            p = s.progress + a
            return ToyState(s.x, s.steps + 1, (p >= 1) | (s.steps >= 2), p >= 1, p, {})


    def toy_policy(key, s):  # refuses to act (valid False) on a small draw
        a = 2 * s.x * jax.random.uniform(key)
        return a, a > 0.1


    def toy_episodes(rollout):
        r = rollout.run_episodes(ToyEnv(), toy_policy, list(range(6)), batch_size=4)
        return [r.success.tolist(), r.length.tolist(), np.round(r.final_progress, 6).tolist(),
                r.ended_invalid.tolist(), r.env_steps]


    out = {"initialized": initialized, "processes": jax.process_count(),
           "mesh": int(sharding.world_mesh().devices.size)}
    # 1. A [4] batch split over the mesh: a sum across it, and the batch read back whole.
    x = sharding.shard_worlds(np.arange(4.0, dtype=np.float32))
    out["local_shards"] = len(x.addressable_shards)
    out["sum"] = float(jax.jit(lambda a: jnp.sum(a * a))(x))
    out["doubled"] = sharding.to_host(jax.jit(lambda a: 2 * a)(x)).tolist()
    keys = sharding.shard_worlds(jax.random.split(jax.random.key(1), 4))
    out["uniform"] = sharding.to_host(jax.jit(jax.vmap(jax.random.uniform))(keys)).tolist()
    # 2. Three BC updates, the batch of 2 split over the mesh (gradients summed across it).
    sys.path.insert(0, sys.argv[2])
    import tiny_bc
    losses, state, nets = tiny_bc.three_updates(sharding)
    out["bc"] = losses
    # 3. Six episodes of a toy env in batches of 4 (the last padded), worlds split over the mesh.
    from hclm_jax.training import rollout
    out["episodes"] = toy_episodes(rollout)
    # 4. A checkpoint and a metrics record in the shared directory, written once.
    run = Path(sys.argv[1])
    ckpt = checkpoints.CheckpointManager(run / "checkpoints", {"test": 1})
    ckpt.save(3, state, {"eval/success_rate": 0.5})
    restored, meta = ckpt.restore(bc_update.abstract_train_state(nets), "latest")
    same = jax.tree.map(lambda a, b: bool(np.array_equal(np.asarray(a), b)),
                        restored, sharding.to_host(state))
    out["restored_equal"] = all(jax.tree.leaves(same))
    out["meta_step"] = meta["step"]
    metrics.MetricsWriter(run).write(3, {"train/loss": losses[-1][0]})
    sharding.sync("test-written")
    out["metrics_lines"] = len(metrics.read_metrics(run))
    print("RESULT " + json.dumps(out))
''')


def _env(**extra):
    env = dict(os.environ)
    for k in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID",
              "HCLM_JAX_DEVICES"):
        env.pop(k, None)
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if not f.startswith("--xla_force_host_platform_device_count"))
    env["JAX_PLATFORMS"] = "cpu"
    env.update(extra)
    return env


def _result(stdout: str) -> dict:
    lines = [l for l in stdout.splitlines() if l.startswith("RESULT ")]
    assert lines, stdout[-2000:]
    return json.loads(lines[-1][len("RESULT "):])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _one_and_two(script, one_dir, two_dir, *args):
    """``script`` run alone, then as two processes on localhost: (one's RESULT, two RESULTs)."""
    one = subprocess.run([sys.executable, "-c", script, str(one_dir), *args], cwd=REPO,
                         env=_env(), capture_output=True, text=True, timeout=900)
    assert one.returncode == 0, one.stderr[-3000:]
    address = f"localhost:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", script, str(two_dir), *args], cwd=REPO,
                              env=_env(JAX_COORDINATOR_ADDRESS=address, JAX_NUM_PROCESSES="2",
                                       JAX_PROCESS_ID=str(i)),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=1200)
            assert p.returncode == 0, stderr[-3000:]
            outs.append(_result(stdout))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return _result(one.stdout), outs


# The two-process runs: 3 processes compiling at once take about 10 minutes of the shared 2-core
# CPU (session 13), so they run with ``-m slow``; the initializer's checks below run in CI.
@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    one_dir, two_dir = tmp_path_factory.mktemp("one"), tmp_path_factory.mktemp("two")
    one, two = _one_and_two(SCRIPT, one_dir, two_dir, TESTS)
    return one, two, two_dir


@pytest.mark.slow
def test_two_processes_form_one_mesh(runs):
    one, two, _ = runs
    assert not one["initialized"] and one["processes"] == 1 and one["mesh"] == 1
    for r in two:
        assert r["initialized"] and r["processes"] == 2 and r["mesh"] == 2
        assert r["local_shards"] == 1  # each process holds half of the [4] batch


@pytest.mark.slow
def test_two_processes_compute_what_one_does(runs):
    one, two, _ = runs
    assert one["sum"] == 14.0
    for r in two:
        assert r["sum"] == one["sum"]
        assert r["doubled"] == one["doubled"] == [0.0, 2.0, 4.0, 6.0]
        assert r["uniform"] == one["uniform"]
        np.testing.assert_allclose(r["bc"], one["bc"], rtol=1e-4, atol=1e-6)
        assert r["episodes"] == one["episodes"]
    success, length, _, invalid, env_steps = one["episodes"]
    assert len(success) == 6 and 0 < sum(success) < 6 and env_steps == sum(length)
    assert np.ravel(one["bc"])[0] != np.ravel(one["bc"])[-1]  # the updates changed the params


@pytest.mark.slow
def test_two_processes_write_files_once(runs):
    one, two, two_dir = runs
    for r in (one, *two):
        assert r["restored_equal"] and r["meta_step"] == 3 and r["metrics_lines"] == 1
    assert [p.name for p in (two_dir / "checkpoints").iterdir() if p.name.startswith("step_")] \
        == ["step_00000003"]
    assert not list(two_dir.rglob("*.tmp"))


HCLM_SCRIPT = textwrap.dedent('''
    import dataclasses, json, sys
    from hclm_jax import sharding
    initialized = sharding.maybe_initialize_distributed()
    import jax
    from hclm_jax.training import hrl_train, metrics
    from tests.test_hrl_train import _config, _task, _untimed, numpy_variables

    cfg = _config(epochs=1)  # small preset, the two-block test task, 2 worlds, 2-episode phases
    res = hrl_train.run_hclm(_task(), cfg, sys.argv[1], "oracle",
                             init_variables=numpy_variables(cfg, 0))
    out = {"processes": jax.process_count(), "mesh": int(sharding.world_mesh().devices.size),
           "records": [_untimed(r) for r in metrics.read_metrics(sys.argv[1])],
           "test_success": res["test_success"], "updates": res["updates"]}
    if jax.process_count() > 1:  # several seeds in one run stay one-process runs
        try:
            hrl_train.run_hclm(_task(), dataclasses.replace(cfg, seeds=(0, 1)),
                               sys.argv[1] + "-seeds", "oracle")
            out["seeds_refused"] = ""
        except ValueError as e:
            out["seeds_refused"] = str(e)
    print("RESULT " + json.dumps(out))
''')


# An HCLM run over two processes (the real MJX env, DLAN's policy and update, replay, validation,
# test, files) against the same run in one process: about 7 minutes of this 2-core CPU.
@pytest.mark.slow
def test_an_hclm_run_over_two_processes_is_the_one_process_run(tmp_path):
    one, two = _one_and_two(HCLM_SCRIPT, tmp_path / "one", tmp_path / "two")
    assert one["processes"] == 1 and one["updates"] > 0
    assert [r["step"] for r in one["records"]] == [1, 1]  # epoch 1, then the test
    for r in two:
        assert r["processes"] == 2 and r["mesh"] == 2  # each process steps one of the 2 worlds
        assert r["updates"] == one["updates"] and r["test_success"] == one["test_success"]
        assert len(r["records"]) == len(one["records"])
        for a, b in zip(one["records"], r["records"]):
            assert a.keys() == b.keys()
            for k in a:
                if isinstance(a[k], float):  # losses and Q values: gradients summed across hosts
                    np.testing.assert_allclose(b[k], a[k], rtol=1e-4, atol=1e-6, err_msg=k)
                else:
                    assert b[k] == a[k], k
        assert "train in one process" in r["seeds_refused"]
    # Files written once: one metrics line per record, one checkpoint, results and curve.
    run = tmp_path / "two"
    assert len((run / "metrics.jsonl").read_text().splitlines()) == len(one["records"])
    assert [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith("step_")] \
        == ["step_00000001"]
    assert json.loads((run / "results.json").read_text())["updates"] == one["updates"]
    assert (run / "learning_curve.png").exists() and not list(run.rglob("*.tmp"))


def test_initializer_is_a_no_op_without_the_variables(monkeypatch):
    from hclm_jax import sharding

    for k in sharding.DISTRIBUTED_ENV:
        monkeypatch.delenv(k, raising=False)
    assert sharding.maybe_initialize_distributed() is False
    assert sharding.is_main_process()
    sharding.sync("alone")  # one process: returns at once


@pytest.mark.parametrize("env, msg", [
    ({"JAX_COORDINATOR_ADDRESS": "localhost:1"}, "JAX_NUM_PROCESSES, JAX_PROCESS_ID not"),
    ({"JAX_COORDINATOR_ADDRESS": "localhost:1", "JAX_NUM_PROCESSES": "two",
      "JAX_PROCESS_ID": "0"}, "must be integers"),
    ({"JAX_COORDINATOR_ADDRESS": "localhost:1", "JAX_NUM_PROCESSES": "2",
      "JAX_PROCESS_ID": "2"}, "must lie in"),
])
def test_initializer_rejects_incomplete_settings(monkeypatch, env, msg):
    from hclm_jax import sharding

    for k in sharding.DISTRIBUTED_ENV:
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    with pytest.raises(ValueError, match=msg):
        sharding.maybe_initialize_distributed()
