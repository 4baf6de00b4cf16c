"""BC training: config checks, demo dataset -> training data, batched update overfits, greedy
agent actions, resume equals an uninterrupted run, keep-best by validation; CLI smoke (slow)."""
import dataclasses
import json
import subprocess
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace
from hclm_jax.algorithms import bc
from hclm_jax.networks.transporter import TransporterConfig
from hclm_jax.training import bc_train, bc_update, checkpoints, demos, metrics
import tiny_bc
from test_checkpoints import numpy_init

COLOURS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
TINY = 32  # side of the corner of the heightmap that tiny-network tests train on
NET = tiny_bc.transporter(place_rotations=4, side=TINY)


def _episode(rng, t, seed):
    """An episode of T steps: three 6 px squares in the top-left 32 x 32 corner of a 320 x 160
    heightmap; pick label: the red square's centre, place label: the green one's, rot random
    in [0, 4)."""
    rgb = np.zeros((t, *workspace.IMAGE_SHAPE, 3), np.uint8)
    p0, p1 = np.zeros((t, 2), np.int32), np.zeros((t, 2), np.int32)
    for i in range(t):
        # Three distinct cells of a 4 x 4 grid of 8 px cells: the squares never overlap.
        cells = rng.choice(16, size=3, replace=False)
        corners = np.stack([cells // 4, cells % 4], -1) * 8 + rng.integers(0, 3, size=(3, 2))
        for colour, (r, c) in zip(COLOURS, corners):
            rgb[i, r:r + 6, c:c + 6] = colour
        p0[i], p1[i] = corners[0] + 3, corners[1] + 3
    height = ((rgb.sum(-1) > 0) * 0.04).astype(np.float16)
    return {"rgb": rgb, "height": height, "p0": p0, "p1": p1,
            "rot": rng.integers(0, 4, size=t).astype(np.int32),
            "reward": np.ones(t, np.float32), "progress": np.linspace(0.5, 1, t).astype(np.float32),
            "seed": np.int64(seed)}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("demos") / "tiny"
    demos.write_dataset(path, "block-insertion", None,
                        [_episode(rng, 2, 0), _episode(rng, 2, 2), _episode(rng, 1, 4)])
    return demos.open_dataset(path, expect_task="block-insertion")


def _corner(data):
    """The tiny-network view of full-size transitions: their top-left 32 x 32 corner."""
    return {**data, "rgb": data["rgb"][:, :TINY, :TINY], "height": data["height"][:, :TINY, :TINY]}


def _config(**kw):
    """The tests' run settings; the overfit and resume tests share one compiled chunk of 25
    updates at batch 4 without augmentation (``test_preprocess_augments_labels_with_images``
    covers augmentation)."""
    return tiny_bc.train_config(NET, **{**dict(steps=50, batch_size=4, log_every=25,
                                               eval_every=25), **kw})


def test_config_presets_and_errors():
    small = bc_train.preset_config("small", "block-insertion", "two-stream")
    assert small.network.backbone == "two_stream" and not small.network.two_stream.use_clip
    assert small.steps == 20 and small.n_demos == 2
    default = bc_train.preset_config("default", method="transporter", steps=None, batch_size=4)
    assert default.network.resnet.width == 64 and default.batch_size == 4 and default.steps == 6000
    # The transport correlation by FFT (4.7x the conv's BC update rate on an H100) but for the
    # smoke preset, which keeps Ravens' convolution.
    assert default.network.correlation == "fft" and small.network.correlation == "conv"
    clip = bc_train.preset_config("default", method="two-stream", clip_weights="rn50.npz")
    assert clip.network.two_stream.use_clip and clip.network.two_stream.clip_weights == "rn50.npz"
    with pytest.raises(ValueError, match="valid methods: transporter, two-stream"):
        bc_train.preset_config("small", method="hclm-ish")
    with pytest.raises(ValueError, match="valid presets"):
        bc_train.preset_config("huge")
    with pytest.raises(ValueError, match="multiple of log_every"):
        _config(eval_every=30)
    with pytest.raises(ValueError, match="backbone"):
        _config(method="two-stream")
    # The checkpoint config rebuilds the run's networks, optimizer and data settings.
    cfg = _config()
    rebuilt = checkpoints.from_jsonable(bc_train.TrainConfig,
                                        json.loads(json.dumps(cfg.checkpoint_config())))
    assert rebuilt.network == cfg.network and rebuilt.bc == cfg.bc and rebuilt.n_demos == 2


def test_dataset_to_training_data(dataset):
    data = bc_train.transitions_from_dataset(dataset, n_demos=2)
    assert data["rgb"].shape == (4, 320, 160, 3) and data["rgb"].dtype == np.uint8
    assert data["height"].dtype == np.float16
    ep0 = dataset.episode(0)
    np.testing.assert_array_equal(data["p0"][:2], ep0["p0"])
    bc_train.check_transitions(data, TransporterConfig())
    assert len(bc_train.transitions_from_dataset(dataset)["p0"]) == 5
    with pytest.raises(ValueError, match="3 episodes; 4 demos"):
        bc_train.transitions_from_dataset(dataset, n_demos=4)
    with pytest.raises(ValueError, match="shape"):
        bc_train.check_transitions(data, NET)  # 320 x 160 data, 32 x 32 network
    bad = {**_corner(data), "rot": np.full(4, 4, np.int32)}
    with pytest.raises(ValueError, match=r"rot.*\[0, 4\)"):
        bc_train.check_transitions(bad, NET)


def test_batched_update_overfits_tiny_dataset(dataset):
    data = bc_train.device_data(_corner(bc_train.transitions_from_dataset(dataset, n_demos=2)))
    cfg = _config()
    nets = bc_train.make_networks(cfg.network, cfg.bc.learning_rate)
    state = bc_train.init_train_state(nets, jax.random.key(0), init_fn=numpy_init)
    chunk = bc_train.make_chunk_fn(nets, cfg)
    x = workspace.network_input(data["rgb"], data["height"].astype(jnp.float32))
    labels = (data["p0"], data["p1"], data["rot"])
    evaluate = jax.jit(lambda s: (bc_update._ce_and_accuracy(nets.pick.apply({"params": s.pick.params}, x),
                                                            labels[0], jnp.zeros_like(labels[2])),
                                  bc_update._ce_and_accuracy(
                                      nets.place.apply({"params": s.place.params}, x, labels[0]),
                                      labels[1], labels[2])))
    (loss0_pick, _), (loss0_place, _) = evaluate(state)
    key = jax.random.key(1)
    for i in range(16):
        state, m = chunk(state, data, jax.random.fold_in(key, i))
        (loss_pick, acc_pick), (loss_place, acc_place) = evaluate(state)
        if acc_pick == 1.0 and acc_place == 1.0:
            break
    assert int(state.step) == 25 * (i + 1)
    assert float(acc_pick) == 1.0 and float(acc_place) == 1.0, (i, loss_pick, loss_place)
    assert loss_pick < 0.5 * loss0_pick and loss_place < 0.5 * loss0_place
    assert set(m) == {"loss_pick", "loss_place", "acc_pick", "acc_place", "augment_applied"}


def test_preprocess_augments_labels_with_images(dataset):
    """The update's augmentation moves images and labels together (labels stay on their
    squares), per sample of the batch."""
    data = _corner(bc_train.transitions_from_dataset(dataset, n_demos=2))
    batch = {k: jnp.asarray(v) for k, v in data.items()}
    pre = jax.jit(lambda b, k: bc_train.preprocess(bc.BCConfig(), b, k))
    x, p0, p1, rot, applied = pre(batch, jax.random.key(5))
    assert x.shape == (4, TINY, TINY, 6) and bool(applied.any())
    np.testing.assert_array_equal(rot, data["rot"])
    red = workspace.normalize_color(jnp.asarray(COLOURS[0]))
    green = workspace.normalize_color(jnp.asarray(COLOURS[1]))
    for i in range(4):
        np.testing.assert_allclose(x[i, p0[i, 0], p0[i, 1], :3], red, rtol=1e-6)
        np.testing.assert_allclose(x[i, p1[i, 0], p1[i, 1], :3], green, rtol=1e-6)
    assert not np.array_equal(np.asarray(p0)[applied], data["p0"][np.asarray(applied)])


def test_agent_gives_valid_greedy_actions():
    net = dataclasses.replace(NET, place_rotations=36)
    nets = bc_train.make_networks(net, 1e-4)
    state = bc_train.init_train_state(nets, jax.random.key(0), init_fn=numpy_init)
    agent = bc_train.TransporterAgent.from_state(net, state)
    rng = np.random.default_rng(3)
    rgb = jnp.asarray(rng.integers(0, 256, size=(3, TINY, TINY, 3)), jnp.uint8)
    height = jnp.asarray(rng.uniform(0, 0.1, size=(3, TINY, TINY)), jnp.float32)
    action = agent.act(rgb, height)
    assert action.p0.shape == (3, 2) and action.rot.shape == (3,)
    assert np.all(np.asarray(action.primitive) == 1)
    for p in (action.p0, action.p1):
        assert np.all((np.asarray(p) >= 0) & (np.asarray(p) < TINY))
    assert np.all((np.asarray(action.rot) >= 0) & (np.asarray(action.rot) < 36))
    # It is the argmax of the logits: pick first, then place given that pick.
    x = workspace.network_input(rgb, height)
    pick_logits = jax.jit(nets.pick.apply)({"params": state.pick.params}, x)
    flat = np.asarray(pick_logits).reshape(3, -1).argmax(-1)
    np.testing.assert_array_equal(np.asarray(action.p0), np.stack(np.divmod(flat, TINY), -1))
    place_logits = np.asarray(jax.jit(nets.place.apply)({"params": state.place.params}, x, action.p0))
    flat = place_logits.reshape(3, -1).argmax(-1)
    r, rest = np.divmod(flat, TINY * TINY)
    np.testing.assert_array_equal(np.asarray(action.rot), r)
    np.testing.assert_array_equal(np.asarray(action.p1), np.stack(np.divmod(rest, TINY), -1))
    # The rollout policy signature, on one (unbatched) env state.
    obs = types.SimpleNamespace(rgb=rgb[1], height=height[1])
    one, valid = agent.policy(jax.random.key(0), types.SimpleNamespace(obs=obs))
    assert one.p0.shape == (2,) and bool(valid)
    np.testing.assert_array_equal(one.p1, action.p1[1])
    # Its value for the implicit-greedy ablation: the largest softmax probability of the pick map,
    # beside the same action.
    probs = np.asarray(jax.nn.softmax(np.asarray(pick_logits).reshape(3, -1), axis=-1))
    batch_state = types.SimpleNamespace(obs=types.SimpleNamespace(rgb=rgb, height=height))
    valued, valid, value = agent.valued_policy(None, batch_state)
    np.testing.assert_array_equal(np.asarray(valued.p1), np.asarray(action.p1))
    assert np.all(np.asarray(valid))
    np.testing.assert_allclose(value, probs.max(-1), rtol=1e-5)
    one_valued, _, one_value = agent.valued_policy(None, types.SimpleNamespace(obs=obs))
    np.testing.assert_array_equal(one_valued.p0, action.p0[1])
    np.testing.assert_allclose(one_value, probs[1].max(), rtol=1e-5)
    from hclm_jax.training import hrl_train

    assert hrl_train.valued_option(agent.policy) == agent.valued_policy
    assert hrl_train.valued_option(lambda key, state: None) is None


@pytest.mark.slow  # about 2 min; CI time (session 24). The fast suite resumes BC in tests/test_kill_resume.py
def test_resume_equals_uninterrupted_run_and_keeps_best(dataset, tmp_path):
    data = _corner(bc_train.transitions_from_dataset(dataset, n_demos=2))
    calls = []

    def fake_eval(agent, seeds):  # validation success 0.5 then 0.0: the best is step 25
        calls.append(len(seeds))
        return {"success_rate": [0.5, 0.0][(len(calls) - 1) % 2], "mean_length": 2.0,
                "episodes": len(seeds)}

    full = bc_train.make_train(_config(), data, tmp_path / "a", fake_eval, init_fn=numpy_init,
                               progress=False)(jax.random.key(0))
    half = bc_train.make_train(_config(steps=25), data, tmp_path / "b", fake_eval,
                               init_fn=numpy_init, progress=False)(jax.random.key(0))
    assert int(half.state.step) == 25
    with pytest.raises(checkpoints.CheckpointError, match="resume"):
        bc_train.make_train(_config(), data, tmp_path / "b", fake_eval, progress=False)(jax.random.key(0))
    with pytest.raises(checkpoints.CheckpointError, match="different config"):
        bc_train.make_train(_config(batch_size=3), data, tmp_path / "b", fake_eval, resume=True,
                            progress=False)(jax.random.key(0))
    resumed = bc_train.make_train(_config(), data, tmp_path / "b", fake_eval, resume=True,
                                  progress=False)(jax.random.key(0))
    assert resumed.resumed_from == 25 and int(resumed.state.step) == 50
    # Same step, params and optimizer state as the uninterrupted run, bit for bit.
    for a, b in zip(jax.tree_util.tree_leaves(full.state), jax.tree_util.tree_leaves(resumed.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Keep-best by validation success: step 25 (0.5) is kept beside the latest, step 50.
    assert full.best_step == 25 and checkpoints.CheckpointManager(full.checkpoint_dir).steps() == [25, 50]
    agent, cfg, step = bc_train.load_agent(tmp_path / "a")
    assert step == 25 and cfg.network == NET
    records = metrics.read_metrics(tmp_path / "b")
    assert [r["step"] for r in records] == [25, 50]
    for r in records:
        assert r["train/steps_per_s"] > 0 and r["wall_time"] >= 0
        assert "eval/success_rate" in r and 0 <= r["train/augment_applied"] <= 1
    assert records[1]["wall_time"] >= records[0]["wall_time"]  # resumed writer continues the clock


def test_time_budget_stops_after_the_chunk_with_a_checkpoint(dataset, tmp_path):
    data = _corner(bc_train.transitions_from_dataset(dataset, n_demos=2))
    evals = []

    def fake_eval(agent, seeds):
        evals.append(len(seeds))
        return {"success_rate": 0.5, "mean_length": 1.0, "episodes": len(seeds)}

    with pytest.raises(ValueError, match="time_budget_s"):
        _config(time_budget_s=-1.0)
    out = bc_train.make_train(_config(time_budget_s=1e-6), data, tmp_path / "r", fake_eval,
                              init_fn=numpy_init, progress=False)(jax.random.key(0))
    # One chunk of 25 of the 50 updates, then validation and a checkpoint, then stop.
    assert out.stopped_by_time_budget and out.steps_done == 25 and int(out.state.step) == 25
    assert evals == [2] and checkpoints.CheckpointManager(out.checkpoint_dir).steps() == [25]
    # The run can be resumed to its full length without a budget.
    full = bc_train.make_train(_config(), data, tmp_path / "r", fake_eval, resume=True,
                               progress=False)(jax.random.key(0))
    assert full.steps_done == 50 and not full.stopped_by_time_budget


def test_params_policy_matches_the_agent():
    """The evaluator's policy (weights as an argument, one compile per network config) acts
    like the agent's own."""
    net = dataclasses.replace(NET, place_rotations=36)
    nets = bc_train.make_networks(net, 1e-4)
    state = bc_train.init_train_state(nets, jax.random.key(1), init_fn=numpy_init)
    agent = bc_train.TransporterAgent.from_state(net, state)
    assert bc_train.params_policy(net) is bc_train.params_policy(dataclasses.replace(net))
    rng = np.random.default_rng(4)
    obs = types.SimpleNamespace(rgb=jnp.asarray(rng.integers(0, 256, (TINY, TINY, 3)), jnp.uint8),
                                height=jnp.asarray(rng.uniform(0, 0.1, (TINY, TINY)), jnp.float32))
    st = types.SimpleNamespace(obs=obs)
    want, _ = agent.policy(jax.random.key(0), st)
    got, valid = bc_train.params_policy(net)(agent.variables, jax.random.key(0), st)
    assert bool(valid)
    for f in ("primitive", "p0", "p1", "rot"):
        np.testing.assert_array_equal(np.asarray(getattr(got, f)), np.asarray(getattr(want, f)))


@pytest.mark.slow
def test_cli_smoke_collect_train_test(tmp_path):
    """experiments.train --preset small on block-insertion: 2 demos, 20 updates of width-4
    networks, 2 validation and 2 test episodes; then experiments.evaluate on the checkpoint."""
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "experiments.train", "--task", "block-insertion", "--method",
           "transporter", "--preset", "small", "--run-dir", str(run), "--data-dir",
           str(tmp_path / "data"), "--steps", "10"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                         cwd=Path(__file__).parents[1])
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((run / "results.json").read_text())
    assert results["test_episodes"] == 2 and 0 <= results["test_success_rate"] <= 1
    assert results["clip_weights_used"] is False and (tmp_path / "data").exists()
    ev = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--task", "block-insertion",
                         "--checkpoint", str(run), "--episodes", "2"], capture_output=True,
                        text=True, timeout=600, cwd=Path(__file__).parents[1])
    assert ev.returncode == 0, ev.stderr[-3000:]
    assert "success rate" in ev.stdout
    bad = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--task", "block-insertion",
                          "--checkpoint", str(tmp_path / "missing")], capture_output=True,
                         text=True, timeout=300, cwd=Path(__file__).parents[1])
    assert bad.returncode != 0 and "no checkpoint directory" in bad.stderr
