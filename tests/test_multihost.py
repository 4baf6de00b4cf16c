"""Two processes (``jax.distributed``, CPU collectives over gloo) give the numbers of one process.

``SCRIPT`` runs once alone (no distributed variables: one process, one device) and once as two
processes on localhost started with ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` /
``JAX_PROCESS_ID`` (one CPU device each, so the world mesh spans both processes). Each run
splits a small batch over the mesh, sums across it, runs three BC updates of a tiny Transporter
with the samples split over the processes, and saves and restores a checkpoint and a metrics
record in a shared directory.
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

SCRIPT = textwrap.dedent('''
    import json, sys
    from pathlib import Path
    from hclm_jax import sharding
    initialized = sharding.maybe_initialize_distributed()
    import jax, jax.numpy as jnp, numpy as np
    from hclm_jax.algorithms import bc
    from hclm_jax.networks.resnet import ResNet43Config
    from hclm_jax.networks.transporter import TransporterConfig
    from hclm_jax.training import bc_update, checkpoints, metrics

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
    cfg = TransporterConfig(resnet=ResNet43Config(width=4), image_shape=(32, 32),
                            place_rotations=2, crop_size=8, pad=4)
    nets = bc_update.make_networks(cfg, 1e-3)
    rng = np.random.default_rng(0)
    batch = {"rgb": rng.integers(0, 255, (2, 32, 32, 3)).astype(np.uint8),
             "height": rng.uniform(0, 0.05, (2, 32, 32)).astype(np.float16),
             "p0": np.array([[8, 9], [20, 21]]), "p1": np.array([[16, 12], [10, 25]]),
             "rot": np.array([0, 1])}
    state = sharding.replicate(bc_update.init_train_state(nets, jax.random.key(0)))
    step = jax.jit(lambda s, b, k: bc_update.update_step(nets, bc.BCConfig(augment=False), s, b, k))
    losses = []
    for i in range(3):
        state, m = step(state, sharding.shard_worlds(batch), jax.random.key(i))
        losses.append([float(m["loss_pick"]), float(m["loss_place"])])
    out["bc"] = losses
    # 3. A checkpoint and a metrics record in the shared directory, written once.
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


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    one_dir, two_dir = tmp_path_factory.mktemp("one"), tmp_path_factory.mktemp("two")
    one = subprocess.run([sys.executable, "-c", SCRIPT, str(one_dir)], cwd=REPO, env=_env(),
                         capture_output=True, text=True, timeout=900)
    assert one.returncode == 0, one.stderr[-3000:]
    address = f"localhost:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", SCRIPT, str(two_dir)], cwd=REPO,
                              env=_env(JAX_COORDINATOR_ADDRESS=address, JAX_NUM_PROCESSES="2",
                                       JAX_PROCESS_ID=str(i)),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=900)
            assert p.returncode == 0, stderr[-3000:]
            outs.append(_result(stdout))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return _result(one.stdout), outs, two_dir


def test_two_processes_form_one_mesh(runs):
    one, two, _ = runs
    assert not one["initialized"] and one["processes"] == 1 and one["mesh"] == 1
    for r in two:
        assert r["initialized"] and r["processes"] == 2 and r["mesh"] == 2
        assert r["local_shards"] == 1  # each process holds half of the [4] batch


def test_two_processes_compute_what_one_does(runs):
    one, two, _ = runs
    assert one["sum"] == 14.0
    for r in two:
        assert r["sum"] == one["sum"]
        assert r["doubled"] == one["doubled"] == [0.0, 2.0, 4.0, 6.0]
        assert r["uniform"] == one["uniform"]
        np.testing.assert_allclose(r["bc"], one["bc"], rtol=1e-4, atol=1e-6)
    assert np.ravel(one["bc"])[0] != np.ravel(one["bc"])[-1]  # the updates changed the params


def test_two_processes_write_files_once(runs):
    one, two, two_dir = runs
    for r in (one, *two):
        assert r["restored_equal"] and r["meta_step"] == 3 and r["metrics_lines"] == 1
    assert [p.name for p in (two_dir / "checkpoints").iterdir() if p.name.startswith("step_")] \
        == ["step_00000003"]
    assert not list(two_dir.rglob("*.tmp"))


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
