"""RoManNet baseline (paper V-B): three GR-ConvNets, rotations, TPG, LAE, implicit greedy, update."""
import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax.algorithms import romannet as rm
from hclm_jax.algorithms import romannet_update as ru
from hclm_jax.env.env import PICK_PLACE, PUSH
from hclm_jax.networks.grconvnet import GRConvNet, GRConvNetConfig
from tests.param_init import numpy_variables

TINY_NET = GRConvNetConfig(width=2, n_residual=1)
SHAPE = (12, 8)
CFG = rm.RoManNetConfig(network=TINY_NET, image_shape=SHAPE, place_rotations=4)


Q_FOR_BINS = jax.jit(rm.q_for_bins, static_argnums=(3, 4))
Q_MAPS = jax.jit(rm.q_maps, static_argnums=2)
GREEDY = jax.jit(rm.greedy_action)
SELECT = jax.jit(rm.select_action, static_argnums=5)
LAE = jax.jit(rm.lae_update, static_argnums=3)
TPG = jax.jit(rm.tpg_rewards, static_argnames="config")
CHANGED = jax.jit(rm.scene_changed, static_argnums=2)


@pytest.fixture(scope="module")
def variables():
    """Three nets drawn by NumPy with different seeds (``module.init`` is slow on this CPU);
    ``init_variables``' own tree is checked against them by shape."""
    x = jnp.zeros((1, 16, 16, 4))
    return {n: numpy_variables(GRConvNet(TINY_NET), x, seed=i, kernels="glorot")
            for i, n in enumerate(rm.NETS)}


def _x(b, shape=SHAPE, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=(b,) + shape + (4,)), jnp.float32)


def test_three_independent_grconvnets_and_their_map_shapes(variables):
    tree = jax.eval_shape(lambda k: rm.init_variables(CFG, k), jax.random.PRNGKey(0))
    assert set(tree) == {"push", "pick", "place"}
    assert (jax.tree_util.tree_structure(tree)
            == jax.tree_util.tree_structure(variables))
    k_push = variables["push"]["params"]["conv1"]["kernel"]
    assert k_push.shape == (9, 9, 4, 2)  # RGB-D input, GR-ConvNet's 9x9 first conv
    for other in ("pick", "place"):
        assert not np.allclose(k_push, variables[other]["params"]["conv1"]["kernel"])
    maps = Q_MAPS(variables, _x(2), CFG)
    assert maps.push.shape == (2, 12) + SHAPE
    assert maps.pick.shape == (2, 1) + SHAPE
    assert maps.place.shape == (2, 4) + SHAPE
    assert all(bool(jnp.all(jnp.isfinite(m))) for m in maps)
    # The push net alone makes the push maps: other nets' weights do not touch them.
    swapped = {**variables, "pick": variables["place"]}
    np.testing.assert_array_equal(Q_MAPS(swapped, _x(2), CFG).push, maps.push)
    assert rm.padded_side(SHAPE) == 16 and rm.padded_side((320, 160)) == 360


def test_rotation_bins_rotate_the_input_and_the_map_back(variables):
    """Turning a square input by 90 degrees (``rot90``) gives at bin k the map of bin k + 3 of
    the original input, turned by 90 degrees: each bin sees the input rotated by its own angle
    and its map is rotated back into the image frame (exact at multiples of 90 degrees). Without
    the rotation back, or with the input rotated the other way, the bins do not line up."""
    cfg = rm.RoManNetConfig(network=TINY_NET, image_shape=(16, 16), place_rotations=4)
    x = _x(1, (16, 16), seed=3)
    bins = rm.all_bins(1, 12)
    q = Q_FOR_BINS(variables["push"], x, bins, 12, cfg)[0]
    q90 = Q_FOR_BINS(variables["push"], jnp.rot90(x, 1, axes=(1, 2)), bins, 12, cfg)[0]
    for k in range(12):
        np.testing.assert_allclose(q90[k], jnp.rot90(q[(k + 3) % 12]), atol=1e-4)
    # Bins differ (the net is not rotation invariant), and one bin equals its slice of all bins.
    assert not np.allclose(q[0], q[1], atol=1e-3)
    one = Q_FOR_BINS(variables["push"], x, jnp.array([[5]]), 12, cfg)[0, 0]
    np.testing.assert_allclose(one, q[5], atol=1e-5)
    # Bin 0 is the plain network on the padded input, cropped.
    plain = GRConvNet(TINY_NET).apply(variables["push"], rm._pad_square(x, 24))[0, 4:20, 4:20]
    np.testing.assert_allclose(q[0], plain, atol=1e-5)


def test_tpg_rewards_by_hand():
    f = lambda *a: TPG(*map(jnp.asarray, a), config=CFG)  # noqa: E731
    # is_push, changed, picked, progress_tm1, progress_t, task_failed
    assert tuple(map(float, f(True, True, False, 0.0, 0.0, False))) == (0.5, 0.0, 0.0)
    assert tuple(map(float, f(True, False, False, 0.0, 0.0, False))) == (0.0, 0.0, 0.0)
    assert tuple(map(float, f(True, True, False, 0.0, 0.0, True))) == (0.0, 0.0, 0.0)
    # A pick that held the object and a place that took progress 0.25 -> 0.5: 1 and 1.5.
    assert tuple(map(float, f(False, True, True, 0.25, 0.5, False))) == (0.0, 1.0, 1.5)
    # Held but progress unchanged: the pick counts, the place does not.
    assert tuple(map(float, f(False, True, True, 0.25, 0.25, False))) == (0.0, 1.0, 0.0)
    # Progress fell: neither.
    assert tuple(map(float, f(False, True, True, 0.5, 0.25, False))) == (0.0, 0.0, 0.0)
    h0 = jnp.zeros((10, 10))
    assert bool(CHANGED(h0, h0.at[0, 0].set(0.04), CFG))  # 1 % of the pixels > 0.6 %
    assert not bool(CHANGED(h0, h0, CFG))
    cfg = rm.RoManNetConfig(network=TINY_NET, change_fraction=0.015)
    assert not bool(CHANGED(h0, h0.at[0, 0].set(0.04), cfg))  # 1 of 100 pixels
    assert bool(CHANGED(h0, h0.at[0, :2].set(0.04), cfg))  # 2 of 100
    assert not bool(CHANGED(h0, h0.at[0, :2].set(0.005), cfg))  # below 1 cm
    assert not bool(CHANGED(h0, h0.at[0, :2].set(0.5), cfg))  # above 30 cm


def test_tpg_label_spreads_a_gaussian_around_the_executed_pixel():
    cfg = rm.RoManNetConfig(network=TINY_NET, label_half_size=1, label_sigma=1.0)
    w = np.asarray(rm.tpg_label_weights(jnp.int32(2), jnp.int32(0), (5, 4), cfg))
    e1, e2 = math.exp(-0.5), math.exp(-1.0)
    expected = np.zeros((5, 4))
    expected[1:4, 0:2] = [[e1, e2], [1.0, e1], [e1, e2]]
    np.testing.assert_allclose(w, expected, rtol=1e-6)
    # Loss: sum of weights times Huber(q - y); q = 0 everywhere, y = 2 (linear part: 1.5 each).
    loss, td = rm.label_loss(jnp.zeros((5, 4)), jnp.float32(2.0), jnp.int32(2), jnp.int32(0), cfg)
    np.testing.assert_allclose(float(loss), 1.5 * expected.sum(), rtol=1e-6)
    assert float(td) == -2.0


def test_lae_by_hand():
    s = rm.lae_init(CFG)
    np.testing.assert_array_equal(s.losses, np.ones(10))
    assert float(s.epsilon) == 0.5
    # One loss 0: window mean 0.9, eps = 0.25 tanh(0.9 / 0.66) + 0.75 * 0.5 = 0.594308...
    s1 = LAE(s, jnp.array([0.0]), jnp.array([True]), CFG)
    np.testing.assert_allclose(float(s1.epsilon), 0.25 * math.tanh(0.9 / 0.66) + 0.375, rtol=1e-6)
    np.testing.assert_allclose(float(s1.epsilon), 0.594308, rtol=1e-5)
    np.testing.assert_array_equal(s1.losses, [1.0] * 9 + [0.0])
    # Two losses, the second invalid: only the first enters.
    s2 = LAE(s1, jnp.array([0.2, 9.0]), jnp.array([True, False]), CFG)
    np.testing.assert_allclose(s2.losses, [1.0] * 8 + [0.0, 0.2], rtol=1e-6)
    np.testing.assert_allclose(float(s2.epsilon),
                               0.25 * math.tanh(0.82 / 0.66) + 0.75 * float(s1.epsilon), rtol=1e-6)
    # No valid loss: nothing changes.
    s3 = LAE(s2, jnp.array([5.0]), jnp.array([False]), CFG)
    assert float(s3.epsilon) == float(s2.epsilon)
    # Small losses drive epsilon down towards 0.
    s4 = s
    for _ in range(60):
        s4 = LAE(s4, jnp.array([0.0]), jnp.array([True]), CFG)
    assert float(s4.epsilon) < 1e-6


def test_implicit_greedy_picks_the_global_max_across_the_three_maps():
    push, pick, place = jnp.zeros((12, 6, 4)), jnp.zeros((1, 6, 4)), jnp.zeros((4, 6, 4))
    c = GREEDY(push.at[7, 2, 3].set(3.0), pick.at[0, 1, 1].set(2.0),
                         place.at[2, 5, 0].set(1.0))
    assert int(c.primitive) == PUSH and (int(c.push_k), int(c.push_u), int(c.push_v)) == (7, 2, 3)
    assert float(c.value) == 3.0
    c = GREEDY(push.at[7, 2, 3].set(1.0), pick.at[0, 1, 1].set(2.0),
                         place.at[2, 5, 0].set(0.5))
    assert int(c.primitive) == PICK_PLACE and (int(c.pick_u), int(c.pick_v)) == (1, 1)
    assert (int(c.place_k), int(c.place_u), int(c.place_v)) == (2, 5, 0)
    # The place map's max is the global one: pick&place too (at the pick map's argmax).
    c = GREEDY(push.at[7, 2, 3].set(1.0), pick.at[0, 4, 2].set(0.2),
                         place.at[3, 0, 2].set(5.0))
    assert int(c.primitive) == PICK_PLACE and (int(c.pick_u), int(c.pick_v)) == (4, 2)
    assert (int(c.place_k), int(c.place_u), int(c.place_v)) == (3, 0, 2)
    assert float(c.value) == 5.0 and int(rm.place_bin_to_env(c.place_k, CFG)) == 27


def test_exploration_draws_from_the_top_k_entries():
    q = jnp.arange(12 * 6 * 4, dtype=jnp.float32).reshape(12, 6, 4)
    pick, place = jnp.zeros((1, 6, 4)), jnp.zeros((4, 6, 4))
    cfg = rm.RoManNetConfig(network=TINY_NET, explore_top_k=3)
    top = {(11, 5, 3), (11, 5, 2), (11, 5, 1)}
    seen, prims = set(), set()
    for i in range(30):
        c = SELECT(jax.random.PRNGKey(i), q, pick, place, jnp.float32(1.0), cfg)
        seen.add((int(c.push_k), int(c.push_u), int(c.push_v)))
        prims.add(int(c.primitive))
        assert bool(c.is_random)
    assert seen == top and prims == {PUSH, PICK_PLACE}
    g = SELECT(jax.random.PRNGKey(0), q, pick, place, jnp.float32(0.0), cfg)
    assert not bool(g.is_random) and int(g.primitive) == PUSH and int(g.push_k) == 11


def _batch(b=2):
    i = lambda *v: jnp.array(v, jnp.int32)  # noqa: E731
    return ru.Batch(obs_tm1=_x(b, seed=1), is_push=jnp.array([True, False]),
                    push_k=i(3, 0), push_u=i(4, 0), push_v=i(2, 0), pick_u=i(0, 6),
                    pick_v=i(0, 3), place_k=i(0, 2), place_u=i(0, 9), place_v=i(0, 5),
                    r_push=jnp.array([0.5, 0.0]), r_pick=jnp.array([0.0, 1.0]),
                    r_place=jnp.array([0.0, 1.5]), done_t=jnp.array([False, True]),
                    obs_t=_x(b, seed=2), weights=jnp.ones(b))


def test_a_training_step_lowers_the_loss_on_a_fixed_batch(variables):
    cfg = rm.RoManNetConfig(network=TINY_NET, image_shape=SHAPE, place_rotations=4,
                            learning_rate=3e-3, target_update_period=10_000)
    state = ru.init_train_state(jax.random.PRNGKey(1), cfg, variables=variables)
    # The target copy has buffers of its own (the training runtime donates the whole state).
    for a, b in zip(jax.tree_util.tree_leaves(state.params),
                    jax.tree_util.tree_leaves(state.target_params)):
        assert a.unsafe_buffer_pointer() != b.unsafe_buffer_pointer()
    batch = _batch()
    losses = []
    for _ in range(8):
        state, m, pri = ru.update_step(state, batch, cfg)
        losses.append(float(m["train/loss"]))
    assert pri.shape == (2,) and bool(jnp.all(pri >= 0))
    assert losses[-1] < 0.7 * losses[0], losses
    # Each net learns only from its own primitive: a push-only batch leaves pick and place.
    push_only = batch._replace(is_push=jnp.array([True, True]))
    s2, _, _ = ru.update_step(ru.init_train_state(jax.random.PRNGKey(1), cfg, variables),
                              push_only, cfg)
    for net in ("pick", "place"):
        # SGD's weight decay still shrinks them; the loss gives them no gradient.
        shrunk = jax.tree_util.tree_map(lambda p: p * (1 - cfg.learning_rate * cfg.weight_decay),
                                        variables[net])
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6),
                               s2.params[net], shrunk)
    assert not np.allclose(s2.params["push"]["params"]["conv1"]["kernel"],
                           variables["push"]["params"]["conv1"]["kernel"])


def test_config_checks():
    with pytest.raises(ValueError, match="RoManNetConfig.place_rotations must be a divisor"):
        rm.RoManNetConfig(place_rotations=7)
    with pytest.raises(ValueError, match="RoManNetConfig.push_rotations"):
        rm.RoManNetConfig(push_rotations=16)
    with pytest.raises(ValueError, match="RoManNetConfig.network.in_channels must be 4"):
        rm.RoManNetConfig(network=GRConvNetConfig(in_channels=6))
    with pytest.raises(ValueError, match="RoManNetConfig.lae_beta"):
        rm.RoManNetConfig(lae_beta=1.5)


def test_presets_build_and_the_view_must_match_the_stride():
    from hclm_jax.training import romannet_train as rt

    for preset in ("small", "cpu", "default"):
        cfg = rt.preset_config(preset)
        assert cfg.preset == preset
        assert tuple(cfg.algo.image_shape) == (320 // cfg.obs_stride, 160 // cfg.obs_stride)
    assert rt.preset_config("cpu").algo.place_rotations == 12
    assert rt.preset_config("default").algo.place_rotations == 36
    with pytest.raises(ValueError, match="RoManNetRunConfig.algo.image_shape must be"):
        rt.RoManNetRunConfig(obs_stride=4)
    with pytest.raises(ValueError, match="unknown preset"):
        rt.preset_config("huge")


def test_task_settings_reach_the_run_and_evaluate_finds_the_run(tmp_path, capsys):
    """``--set task.*`` of a RoManNet run joins ``task_settings`` (the paper's Table V trains on
    the pile; checked against the task's config before any work), the checkpoint's config.json
    keeps them and marks the run as RoManNet's, and ``experiments.evaluate`` takes such a run:
    an unfinished one (no results.json) or a ``--policy`` is a one-line error."""
    from experiments import evaluate, train
    from hclm_jax.training import checkpoints, hclm_config, hrl_train, romannet_train as rt

    name = "cluttered-place-red-in-green"
    base = ["--task", name, "--method", "romannet", "--preset", "small"]
    cfg = train._romannet_config(train.parse_args(
        base + ["--set", "task.clutter.layout=pile", "--set", "updates_per_step=2"]))
    assert cfg.task_settings == ("task.clutter.layout=pile",) and cfg.updates_per_step == 2
    assert hclm_config.task_config(name, cfg).clutter.layout == "pile"
    assert hclm_config.task_config(name, cfg, n_additional=10).clutter.n_additional == 10
    with pytest.raises(SystemExit):
        train.parse_args(base + ["--set", "task.clutter.layout=heap"])
    assert "ClutterConfig.layout must be one of" in capsys.readouterr().err
    with pytest.raises(ValueError, match="RoManNetRunConfig.task_settings"):
        dataclasses.replace(cfg, task_settings=("clutter.layout=pile",))
    run = tmp_path / "run"
    checkpoints.CheckpointManager(run / "checkpoints", {"task": name, **cfg.checkpoint_config()})
    assert rt.is_romannet_checkpoint(run) and not hrl_train.is_hclm_checkpoint(run)
    assert rt.config_from_checkpoint(run / "checkpoints").checkpoint_config() == \
        cfg.checkpoint_config()
    hclm_run = tmp_path / "hclm"
    hcfg = hrl_train.preset_config("small")
    checkpoints.CheckpointManager(hclm_run / "checkpoints", {"task": name,
                                                             **checkpoints.to_jsonable(hcfg)})
    assert hrl_train.is_hclm_checkpoint(hclm_run) and not rt.is_romannet_checkpoint(hclm_run)
    capsys.readouterr()
    assert evaluate.main(["--task", name, "--checkpoint", str(run), "--n-additional", "8"]) == 1
    err = capsys.readouterr().err
    assert "results.json is missing" in err and "--resume" in err and len(err.splitlines()) == 1
    assert evaluate.main(["--task", name, "--checkpoint", str(run),
                          "--policy", "pp-random-push"]) == 2
    assert "RoManNet run has no option" in capsys.readouterr().err


def test_evaluation_task_and_saved_results_serve_both_run_kinds(tmp_path, capsys):
    """``hclm_config.evaluation_task`` builds the evaluation's task for HCLM and RoManNet runs
    alike (the run's settings, then n_additional, then the extra ones; a plain name stays a
    name) and refuses what cannot apply; ``saved_results`` turns a missing, corrupt or foreign
    results.json into a CheckpointError that says what to do, and ``experiments.evaluate``
    prints it as one line."""
    from experiments import evaluate
    from hclm_jax.env import tasks
    from hclm_jax.training import checkpoints, hclm_config, romannet_train as rt

    name = "cluttered-place-red-in-green"
    plain = rt.preset_config("small")
    pile = dataclasses.replace(plain, task_settings=("task.clutter.layout=pile",))
    default_cubes = tasks.default_config(name).clutter.n_additional
    assert hclm_config.evaluation_task(name, plain) == (name, name, default_cubes, ())
    task, got, cubes, settings = hclm_config.evaluation_task(
        name, pile, 10, ("task.clutter.cover_prob=0.25",))
    assert got == name and cubes == 10
    assert settings == ("task.clutter.layout=pile", "task.clutter.cover_prob=0.25")
    assert task.config.clutter.layout == "pile" and task.config.clutter.n_additional == 10
    assert task.config.clutter.cover_prob == 0.25
    obj = tasks.make(name)
    assert hclm_config.evaluation_task(obj, pile) == (obj, name, None, pile.task_settings)
    with pytest.raises(ValueError, match="cluttered tasks only"):
        hclm_config.evaluation_task("place-red-in-green", plain, 8)
    with pytest.raises(ValueError, match="Task object"):
        hclm_config.evaluation_task(obj, plain, 8)

    run = tmp_path / "run"
    checkpoints.CheckpointManager(run / "checkpoints", {"task": name, **plain.checkpoint_config()})
    with pytest.raises(checkpoints.CheckpointError, match="is missing.*--resume"):
        hclm_config.saved_results(run, "RoManNet")
    (run / "results.json").write_text('{"task": "cluttered-place-red-in-gr')
    with pytest.raises(checkpoints.CheckpointError, match="is corrupt.*--resume"):
        hclm_config.saved_results(run, "RoManNet")
    capsys.readouterr()
    assert evaluate.main(["--task", name, "--checkpoint", str(run)]) == 1
    err = capsys.readouterr().err
    assert "results.json is corrupt" in err and len(err.splitlines()) == 1
    (run / "results.json").write_text("[1, 2]")
    with pytest.raises(checkpoints.CheckpointError, match="does not name the run's task"):
        hclm_config.saved_results(run, "HCLM")
    (run / "results.json").write_text(json.dumps({"task": name}))
    root, saved = hclm_config.saved_results(run / "checkpoints", "RoManNet")
    assert root == run / "checkpoints" and saved == {"task": name}


def test_report_labels_romannet_runs_as_rl(tmp_path):
    from experiments import report

    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "results.json").write_text(json.dumps({
        "task": "cluttered-block-insertion", "method": "romannet", "test_success_rate": 0.0,
        "test_mean_episode_length": 8.0, "test_episodes": 2, "preset": "small",
        "scale": "smoke", "pick_place_option_kind": "rl"}))
    (run,) = report.collect_runs([tmp_path])
    assert run["method"] == "romannet" and run["option_kind"] == "rl"


# -- RoManNet-demo's pick and place GR-ConvNets by BC (issue 13 item 2; wired: test_romannet_demo) --

def test_demo_pick_place_nets_are_grconvnets_trained_by_bc(variables):
    from hclm_jax.algorithms import romannet_bc

    tree = jax.eval_shape(lambda k: romannet_bc.init_variables(CFG, k), jax.random.PRNGKey(0))
    assert set(tree) == {"pick", "place"}
    names = set(tree["place"]["params"])
    assert {"conv1", "conv2", "conv3", "res0", "deconv1", "deconv2", "deconv3", "q_head"} <= names
    assert tree["pick"]["params"]["conv1"]["kernel"].shape == (9, 9, 4, 2)  # RGB-D, 9x9
    params = {"pick": variables["pick"], "place": variables["place"]}
    batch = romannet_bc.Batch(obs=_x(2, seed=4), pick=jnp.array([[3, 2], [8, 5]]),
                              place=jnp.array([[10, 1], [0, 7]]), place_bin=jnp.array([1, 3]))
    state = romannet_bc.init_state(params, 1e-2)
    losses = []
    for _ in range(6):
        state, m = romannet_bc.update_step(state, batch, CFG, 1e-2)
        losses.append(float(m["loss"]))
    # Chance level is log(12 * 8) + log(4 * 12 * 8) = 10.5; the loss falls from there.
    assert abs(losses[0] - (math.log(96) + math.log(384))) < 0.5
    assert losses[-1] < losses[0] - 1.0, losses


@pytest.mark.slow
def test_small_preset_runs_end_to_end(tmp_path):
    """``run_romannet`` on the two-block task of test_hrl_train: trains, validates, checkpoints,
    tests the best epoch and writes results.json (slow: the env's MJX compile)."""
    from hclm_jax.training import checkpoints, metrics, romannet_train as rt
    from test_hrl_train import TinyPlaceTask

    cfg = rt.preset_config("small", progress=False)
    res = rt.run_romannet(TinyPlaceTask(), cfg, tmp_path / "run")
    on_disk = json.loads((tmp_path / "run" / "results.json").read_text())
    assert on_disk["method"] == "romannet" and on_disk["test_episodes"] == 2
    assert on_disk["best_epoch"] == 1 and 0.0 <= res["test_success_rate"] <= 1.0
    train = [r for r in metrics.read_metrics(tmp_path / "run") if "train/episodes" in r]
    assert len(train) == 1 and train[0]["train/updates"] > 0
    assert np.isfinite(train[0]["train/loss"]) and 0.0 <= train[0]["train/epsilon_lae"] <= 1.0
    assert checkpoints.CheckpointManager(tmp_path / "run" / "checkpoints", None).steps() == [1]
    assert on_disk["task_settings"] == []
    # ``evaluate_run`` (experiments.evaluate's path for RoManNet runs) replays the run's own
    # greedy test on the same seeds, at another batch size: the same episodes, to the step.
    ev = rt.evaluate_run(tmp_path / "run", TinyPlaceTask(), episodes=2, batch_size=1)
    assert ev["success"] == on_disk["test_success"] and ev["length"] == on_disk["test_length"]
    assert (ev["method"], ev["epoch"], ev["pick_place_option_kind"]) == ("romannet", 1, "rl")
    with pytest.raises(ValueError, match="apply to a task given by name"):
        rt.evaluate_run(tmp_path / "run", TinyPlaceTask(), n_additional=8)
