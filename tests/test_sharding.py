"""Worlds and update samples split over several (fake CPU) devices give the numbers of one device.

Each check runs in a subprocess started with ``--xla_force_host_platform_device_count=4`` (the
device count is fixed when JAX starts, so the rest of the suite keeps one device); inside it,
``HCLM_JAX_DEVICES`` switches the world mesh between 1, 2 and 4 devices, so the runs share one
process and its compiled env. The oracle episodes (2 worlds) run on 1 and 2 devices, the BC
updates on 1, 2 and 4 (BC's batch of 2, which 4 devices do not divide, replicated) and the DLAN
updates on 1 and 2 (its batch of 4, two samples per device; 4 devices, one sample each, left out
in session 24 for the suite's time).
"""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent('''
    import json, os, sys
    import jax, jax.numpy as jnp, numpy as np
    from hclm_jax import sharding, workspace
    from hclm_jax.env import tasks
    from hclm_jax.env.env import BatchedEnv, Env
    from hclm_jax.training import rollout, seeds
    from hclm_jax.algorithms import hrl
    from hclm_jax.algorithms.hrl_config import HRLConfig
    from hclm_jax.networks import dlan
    from hclm_jax.networks.two_stream import TwoStreamConfig

    def on(n):
        os.environ[sharding.DEVICES_ENV] = str(n)
        return sharding.world_mesh().devices.size

    out = {"devices": jax.device_count()}
    # 1. Oracle episodes of 2 worlds: same successes, lengths and final progress.
    env = Env(tasks.make("block-insertion"))
    for n in (1, 2):
        out[f"mesh{n}"] = on(n)
        st = BatchedEnv(env).reset(rollout.episode_keys(np.array([3, 4]))[0])
        out[f"reset_devices{n}"] = len(st.obs.height.sharding.device_set)
        res = rollout.run_oracle_episodes(env, seeds.test_seeds(2), 2)
        out[f"episodes{n}"] = [res.success.tolist(), res.length.tolist(),
                               np.round(res.final_progress, 5).tolist()]
    # 2. BC: three updates of a tiny Transporter on 2 samples, samples split over the devices.
    sys.path.insert(0, sys.argv[1])
    import tiny_bc
    for n in (1, 2, 4):
        out[f"mesh{n}"] = on(n)
        out[f"bc{n}"] = tiny_bc.three_updates(sharding)[0]
    # 3. HCLM: three DLAN updates on a batch of 4 split over the devices.
    rng = np.random.default_rng(0)
    tiny = dlan.DLANConfig(two_stream=TwoStreamConfig(use_clip=False, rgb_width=2, decoder_width=4,
                                                      depth_width=2),
                           image_shape=(32, 16), n_rotations=12, high_width=4, high_hidden=8)
    tcfg = hrl.HRLTrainConfig(dlan=tiny, hrl=HRLConfig(learning_rate=3e-3, tau=2))
    obs = workspace.network_input(jnp.asarray(rng.integers(0, 255, (4, 32, 16, 3)), jnp.uint8),
                                  jnp.asarray(rng.uniform(0, 0.05, (4, 32, 16)), jnp.float32))
    u, v, _ = dlan.image_to_map_pixel(16, 8, 3, tiny)
    full = lambda x, dt: jnp.full((4,), x, dt)
    hb = hrl.HRLBatch(obs_tm1=obs, a_high=jnp.array([0, 1, 0, 1]), push_k=full(3, jnp.int32),
                      push_u=full(u, jnp.int32), push_v=full(v, jnp.int32),
                      is_random_push=full(False, bool), r_t=jnp.array([1.0, 0.0, 0.5, 1.0]),
                      done_t=jnp.array([True, False, False, True]), obs_t=obs[::-1],
                      weights=jnp.ones((4,), jnp.float32))
    for n in (1, 2):
        on(n)
        s = sharding.replicate(hrl.init_train_state(jax.random.key(0), tcfg, obs))
        upd = jax.jit(lambda s, b: hrl.update_step(s, sharding.constrain_worlds(b), 3, tcfg))
        losses = []
        for _ in range(3):
            s, m, prio = upd(s, hb)
            losses.append(float(m["train/loss"]))
        out[f"hrl{n}"] = losses
    print("RESULT " + json.dumps(out))
''')


@pytest.fixture(scope="module")
def two_device_run():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env.pop("HCLM_JAX_DEVICES", None)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(Path(__file__).resolve().parent)], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=1800)
    lines = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-3000:]
    return json.loads(lines[-1][len("RESULT "):])


def test_worlds_are_split_over_the_devices(two_device_run):
    r = two_device_run
    assert r["devices"] == 4 and (r["mesh1"], r["mesh2"], r["mesh4"]) == (1, 2, 4)
    assert r["reset_devices1"] == 1 and r["reset_devices2"] == 2


def test_episodes_on_two_devices_equal_one_device(two_device_run):
    assert two_device_run["episodes2"] == two_device_run["episodes1"]
    assert all(two_device_run["episodes1"][0])  # the oracle succeeds on these block-insertion seeds


@pytest.mark.parametrize("which", ["bc", "hrl"])
def test_updates_on_two_and_four_devices_equal_one_device(two_device_run, which):
    one = two_device_run[f"{which}1"]
    import numpy as np

    for n in ((2, 4) if which == "bc" else (2,)):
        np.testing.assert_allclose(two_device_run[f"{which}{n}"], one, rtol=1e-4, atol=1e-6,
                                   err_msg=f"{n} devices")
    assert np.ravel(one)[0] != np.ravel(one)[-1]  # the updates changed the parameters


def test_device_count_setting_is_checked(monkeypatch):
    from hclm_jax import sharding

    monkeypatch.setenv(sharding.DEVICES_ENV, "0")
    with pytest.raises(ValueError, match="device count from 1 to"):
        sharding.device_count()
    monkeypatch.setenv(sharding.DEVICES_ENV, "1")
    assert sharding.device_count() == 1
    sharding.check_divisible(3, "num_envs")


def test_bench_devices_rejects_bad_counts(capsys):
    from experiments import bench

    for argv, msg in ((["--devices", "0"], "--devices must list counts"),
                      (["--devices", "1", "--batch-sizes", "4,8"], "one --batch-sizes value"),
                      (["--devices", "1", "--set", "env.primitive.settle_steps=5"],
                       "--what devices benchmarks")):
        with pytest.raises(SystemExit) as e:
            bench.main(["--what", "devices", *argv])
        assert e.value.code == 2 and msg in capsys.readouterr().err
