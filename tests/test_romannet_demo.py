"""RoManNet-demo on RoManNet's own networks (paper V-B; issue 13 item 2): the pick and place
GR-ConvNets trained by BC (``--method romannet-bc``) as the pick&place option of
``--method romannet-demo``."""
import dataclasses
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import train
from hclm_jax import workspace
from hclm_jax.algorithms import bc, romannet_bc
from hclm_jax.env.env import PICK_PLACE
from hclm_jax.networks.grconvnet import GRConvNet
from hclm_jax.training import checkpoints, hrl_train, romannet_bc_train as rbt, romannet_option
from tests.param_init import numpy_variables

GRCONVNET_LAYERS = {"conv1", "conv2", "conv3", "res0", "deconv1", "deconv2", "deconv3", "q_head"}
CLEAN, CLUTTERED = "block-insertion", "cluttered-block-insertion"


class Obs(NamedTuple):
    rgb: jax.Array
    height: jax.Array


class State(NamedTuple):  # what the option reads of an ``EnvState``
    obs: Obs


@pytest.fixture(scope="module")
def small():
    """The ``small`` preset's config and its two nets drawn by NumPy (``module.init`` is slow
    on this CPU), in the tree ``init_state`` builds."""
    cfg = rbt.preset_config("small", CLEAN)
    side = 92  # romannet.padded_side of the 80 x 40 view
    x = jnp.zeros((1, side, side, 4))
    params = {n: numpy_variables(GRConvNet(cfg.network), x, seed=i, kernels="glorot")
              for i, n in enumerate(romannet_bc.BC_NETS)}
    return cfg, romannet_bc.init_state(params, cfg.bc.learning_rate)


@pytest.fixture(scope="module")
def bc_run(small, tmp_path_factory):
    """A ``romannet-bc`` checkpoint directory of the small preset (one step, as the BC loop
    saves it)."""
    cfg, state = small
    root = tmp_path_factory.mktemp("rbc") / "checkpoints"
    mgr = checkpoints.CheckpointManager(root, cfg.checkpoint_config(), metric="eval/success_rate")
    mgr.save(10, state, {"eval/success_rate": 0.5})
    return root.parent


def _demo_config(checkpoint, method="romannet-demo"):
    return hrl_train.as_method(hrl_train.preset_config("small", str(checkpoint)), method)


def test_the_run_builds_grconvnets_and_romannet_demo_loads_them_as_its_option(small, bc_run):
    cfg, state = small
    # The tree the BC run trains (its restore target) is two GR-ConvNets on the RGB-D view.
    tree = rbt.learner(cfg).abstract().params
    assert set(tree) == {"pick", "place"}
    for net in ("pick", "place"):
        assert GRCONVNET_LAYERS <= set(tree[net]["params"])
        assert tree[net]["params"]["conv1"]["kernel"].shape == (9, 9, 4, cfg.network.width)
    assert (jax.tree_util.tree_structure(tree)
            == jax.tree_util.tree_structure(state.params))
    # romannet-demo's option is that run, loaded as a GRConvNetAgent with those nets.
    demo = _demo_config(bc_run)
    assert demo.option_network == "grconvnet" and demo.hrl.high_level == "alternating"
    assert demo.train.dlan.push_network == "grconvnet"
    policy, name = hrl_train._resolve_pick_place(CLUTTERED, demo, None)
    agent = policy.__self__
    assert isinstance(agent, romannet_option.GRConvNetAgent) and name.startswith("bc romannet-bc")
    assert agent.config.place_rotations == workspace.PLACE_ROTATIONS and agent.stride == 4
    jax.tree_util.tree_map(np.testing.assert_array_equal, agent.variables, state.params)
    assert hrl_train.method_name(demo, name) == "romannet-demo"
    # The renamed variant keeps HCLM's Transporter-family option and says so in its name.
    variant = _demo_config(bc_run, "romannet-demo-two-stream")
    assert variant.option_network == "transporter"
    assert hrl_train.method_name(variant, "bc two-stream runs/x (step 5)") == "romannet-demo-two-stream"
    with pytest.raises(ValueError, match="is a 'romannet-bc' run"):
        hrl_train._resolve_pick_place(CLUTTERED, variant, None)
    # The option's kind is part of the run's checkpoint config (a resume or an evaluation
    # rebuilds it); HCLM's default is left out, so older runs still resume.
    assert demo.checkpoint_config()["option_network"] == "grconvnet"
    assert "option_network" not in hrl_train.preset_config("small").checkpoint_config()


def test_the_option_returns_in_range_pick_and_place_actions(small):
    cfg, state = small
    agent = romannet_option.GRConvNetAgent(cfg.algo, cfg.obs_stride, state.params)
    rng = np.random.default_rng(0)
    b = 2
    obs = Obs(rgb=jnp.asarray(rng.integers(0, 255, (b,) + workspace.IMAGE_SHAPE + (3,)), jnp.uint8),
              height=jnp.asarray(rng.uniform(0, 0.05, (b,) + workspace.IMAGE_SHAPE), jnp.float32))
    action, valid = jax.jit(jax.vmap(agent.policy))(jax.random.split(jax.random.key(0), b),
                                                    State(obs))
    assert bool(jnp.all(valid)) and bool(jnp.all(action.primitive == PICK_PLACE))
    for p in (action.p0, action.p1):
        assert p.shape == (b, 2) and bool(jnp.all(p >= 0))
        assert bool(jnp.all(p < jnp.array(workspace.IMAGE_SHAPE)))
    assert bool(jnp.all((action.rot >= 0) & (action.rot < workspace.PLACE_ROTATIONS)))
    # The pixels are the maps' argmax on the view, at the view pixels' heightmap centres.
    x = romannet_option.view(workspace.network_input(obs.rgb[0], obs.height[0]), 4)
    p0, p1, rot = romannet_bc.greedy_pick_place(state.params, x, cfg.algo)
    np.testing.assert_array_equal(action.p0[0], p0 * 4 + 2)
    np.testing.assert_array_equal(action.p1[0], p1 * 4 + 2)
    assert int(action.rot[0]) == int(rot)


def test_demo_labels_map_onto_the_view():
    cfg = rbt.preset_config("small", CLEAN)
    x6 = jnp.arange(2 * 320 * 160 * 6, dtype=jnp.float32).reshape(2, 320, 160, 6)
    batch = rbt.to_batch(cfg, x6, jnp.array([[10, 7], [319, 159]]), jnp.array([[0, 0], [3, 4]]),
                         jnp.array([5, 35]))
    assert batch.obs.shape == (2, 80, 40, 4)
    np.testing.assert_array_equal(batch.obs[0, 1, 3], x6[0, 6, 14, :4])  # pixel (r 4 + 2, c 4 + 2)
    np.testing.assert_array_equal(batch.pick, [[2, 1], [79, 39]])
    np.testing.assert_array_equal(batch.place, [[0, 0], [0, 1]])
    np.testing.assert_array_equal(batch.place_bin, [5, 35])  # 36 bins: the env's
    np.testing.assert_array_equal(romannet_option.place_bin(jnp.array([0, 1, 2, 35]), 12),
                                  [0, 0, 1, 0])  # nearest of 12
    np.testing.assert_array_equal(romannet_option.env_pixel(jnp.array([[2, 1], [79, 39]]), 4),
                                  [[10, 6], [318, 158]])


def test_bc_loss_falls_on_a_fixed_batch_and_not_with_the_gradient_zeroed(small, monkeypatch):
    """A few Adam steps of the run's update (``sampled_update``: sampling, preprocessing, the
    view and labels, ``romannet_bc.update_step``) on one fixed transition lower the BC loss; the
    same steps with the loss's gradient stopped leave the loss and the nets as they were."""
    cfg, state = small
    cfg = dataclasses.replace(cfg, batch_size=1, bc=bc.BCConfig(learning_rate=1e-2, augment=False))
    rng = np.random.default_rng(1)
    data = {"rgb": jnp.asarray(rng.integers(0, 255, (1, 320, 160, 3)), jnp.uint8),
            "height": jnp.asarray(rng.uniform(0, 0.05, (1, 320, 160)), jnp.float16),
            "p0": jnp.array([[100, 60]]), "p1": jnp.array([[200, 90]]), "rot": jnp.array([7])}

    def run(update, n=4):
        s, losses = state, []
        for i in range(n):
            s, m = update(cfg, s, data, jax.random.key(i))
            losses.append(float(m["loss"]))
        return s, losses

    _, losses = run(jax.jit(rbt.sampled_update, static_argnums=0))
    assert losses[-1] < losses[0] - 0.5, losses
    real = romannet_bc.loss_fn
    monkeypatch.setattr(romannet_bc, "loss_fn",
                        lambda p, b, c: real(jax.lax.stop_gradient(p), b, c))
    # Eagerly through update_step's Python body, so that the stopped gradient is traced.
    monkeypatch.setattr(romannet_bc, "update_step", romannet_bc.update_step.__wrapped__)
    frozen, flat = run(rbt.sampled_update, n=2)
    assert flat[1] == pytest.approx(flat[0], abs=1e-5) and flat[0] == pytest.approx(losses[0], abs=1e-4)
    jax.tree_util.tree_map(np.testing.assert_array_equal, frozen.params, state.params)


def test_a_romannet_bc_run_trains_validates_tests_and_keeps_its_best_step(small, tmp_path,
                                                                          monkeypatch):
    """``run_experiment`` of ``--method romannet-bc`` through ``bc_train``'s loop (demos replaced
    by two synthetic transitions, episodes by a fake evaluator that reads the weights): 4
    updates, validations at steps 2 and 4, the test of the best step, results.json and a
    loadable option. (Session 16: the several-seed loop's ``config.run_seeds`` had broken every
    romannet-bc run with an AttributeError that no test reached.)"""
    from hclm_jax.training import bc_train

    cfg, state = small
    cfg = dataclasses.replace(cfg, steps=4, batch_size=1, log_every=2, eval_every=2,
                              eval_episodes=2, test_episodes=3, compare_untrained=False)
    rng = np.random.default_rng(2)
    data = {"rgb": rng.integers(0, 255, (2, 320, 160, 3)).astype(np.uint8),
            "height": rng.uniform(0, 0.05, (2, 320, 160)).astype(np.float16),
            "p0": np.array([[100, 60], [150, 80]], np.int32),
            "p1": np.array([[200, 90], [250, 40]], np.int32), "rot": np.array([7, 20], np.int32)}
    # NumPy-drawn nets, copied: the loop donates its state, and the module's fixture is shared.
    monkeypatch.setattr(rbt, "init_state", lambda config, key: jax.tree.map(jnp.copy, state))
    monkeypatch.setattr(bc_train, "load_or_collect_demos", lambda *a, **k: None)
    monkeypatch.setattr(bc_train, "transitions_from_dataset", lambda *a, **k: data)
    seen = []

    def fake_eval(agent, seeds):
        assert isinstance(agent, romannet_option.GRConvNetAgent)
        seen.append(len(seeds))
        leaf = np.asarray(max(jax.tree.leaves(agent.variables), key=np.size), np.float64)
        return {"success_rate": float(np.abs(leaf).mean()), "mean_length": 1.0,
                "episodes": len(seeds)}

    res = rbt.run_experiment(cfg, tmp_path / "run", tmp_path / "demos", progress=False,
                             evaluator_factory=lambda task, batch: fake_eval)
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["method"] == "romannet-bc" and saved["steps_done"] == 4
    assert seen[:2] == [2, 2] and seen[-1] == 3 and saved["test_episodes"] == 3
    assert saved["best_step"] in (2, 4) and res["test_success_rate"] == saved["test_success_rate"]
    agent, _, step = rbt.load_agent(tmp_path / "run", "best")
    assert step == saved["best_step"]
    assert fake_eval(agent, [0])["success_rate"] == pytest.approx(saved["test_success_rate"])
    trained = jax.tree.leaves(agent.variables)
    assert any(not np.array_equal(a, b) for a, b in zip(trained, jax.tree.leaves(state.params)))


def _write_bc_config(root, method, task):
    (root / "checkpoints").mkdir(parents=True)
    (root / "checkpoints" / "config.json").write_text(json.dumps(
        {"format_version": checkpoints.FORMAT_VERSION, "config": {"method": method, "task": task}}))
    return root


@pytest.mark.parametrize("kind", ["missing", "two-stream", "other-task"])
def test_cli_refuses_romannet_demo_with_a_bad_option_checkpoint(kind, tmp_path, capsys):
    path = {"missing": lambda: tmp_path / "nothing",
            "two-stream": lambda: _write_bc_config(tmp_path / "ts", "two-stream", CLEAN),
            "other-task": lambda: _write_bc_config(tmp_path / "rb", "romannet-bc",
                                                   "place-red-in-green")}[kind]()
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--task", CLUTTERED, "--method", "romannet-demo", "--preset", "small",
                          "--option-checkpoint", str(path)])
    assert e.value.code == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("python")]
    assert len(err) == 1 and "error: --option-checkpoint: option checkpoint" in err[0]
    assert {"missing": "no checkpoint directory", "two-stream": "is a 'two-stream' run",
            "other-task": "was trained on 'place-red-in-green'"}[kind] in err[0]
    assert f"--task {CLEAN} --method romannet-bc" in err[0]
    # The right kind of run is accepted, and the two-stream variant accepts a two-stream run.
    good = _write_bc_config(tmp_path / "good", "romannet-bc", CLEAN)
    args = train.parse_args(["--task", CLUTTERED, "--method", "romannet-demo", "--preset", "small",
                             "--option-checkpoint", str(good)])
    assert args.method == "romannet-demo"
    if kind == "two-stream":
        train.parse_args(["--task", CLUTTERED, "--method", "romannet-demo-two-stream",
                          "--preset", "small", "--option-checkpoint", str(path)])


def test_cli_knows_romannet_bc_on_clean_tasks_only(capsys):
    args = train.parse_args(["--task", CLEAN, "--method", "romannet-bc", "--preset", "small",
                             "--steps", "10"])
    cfg = train._romannet_bc_config(args)
    assert cfg.steps == 10 and cfg.place_rotations == 36 and cfg.method == "romannet-bc"
    with pytest.raises(SystemExit):
        train.parse_args(["--task", CLUTTERED, "--method", "romannet-bc"])
    assert "trains pick/place by BC on clean tasks" in capsys.readouterr().err


def test_report_shows_only_the_grconvnet_romannet_demo_as_the_papers_row(tmp_path):
    from experiments import report

    for name, method, option in (("a", "romannet-demo", "bc romannet-bc runs/x (step 1)"),
                                 ("b", "romannet-demo-two-stream", "bc two-stream runs/y (step 1)"),
                                 ("c", "romannet-demo", "bc two-stream runs/y (step 1)")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({
            "task": CLUTTERED, "method": method, "test_success_rate": 0.5,
            "test_mean_episode_length": 4.0, "test_episodes": 2, "preset": "default",
            "scale": "paper", "pick_place_option": option, "pick_place_option_kind": "bc"}))
    runs = report.collect_runs([tmp_path])
    assert sorted(r["method"] for r in runs) == ["romannet-demo", "romannet-demo-two-stream",
                                                 "romannet-demo-two-stream"]
    rows = [line for line in report.table_cluttered(runs)
            if line.startswith(f"| {CLUTTERED} |") and "RoManNet-demo" in line]
    assert len(rows) == 1 and "/a/" in rows[0]


@pytest.mark.parametrize("method, option", [("romannet-demo", "romannet-bc"),
                                            ("romannet-demo-two-stream", "two-stream")])
def test_pipeline_trains_the_methods_option_first_when_missing(method, option, tmp_path,
                                                               monkeypatch):
    """``run_pipeline``: romannet-demo trains (if missing) and uses a romannet-bc run at
    runs/<clean task>-romannet-bc, the two-stream variant a two-stream run (trainers stubbed)."""
    from hclm_jax.training import bc_train

    trained, ran = [], []

    def fake_bc(cfg, run_dir, dataset, **kw):
        trained.append((cfg.method, str(run_dir)))

    monkeypatch.setattr(rbt, "run_experiment", fake_bc)
    monkeypatch.setattr(bc_train, "run_experiment", fake_bc)
    monkeypatch.setattr(hrl_train, "run_hclm", lambda task, cfg, run_dir, **kw: ran.append(cfg))
    monkeypatch.chdir(tmp_path)
    hrl_train.run_pipeline(CLUTTERED, "small", method=method, progress=False)
    assert trained == [(option, f"runs/{CLEAN}-{option}")]
    (cfg,) = ran
    assert cfg.pick_place_checkpoint == f"runs/{CLEAN}-{option}"
    assert cfg.option_network == ("grconvnet" if option == "romannet-bc" else "transporter")


# -- a romannet-bc run in experiments.evaluate / render / report (issue 13 item 2) ------------

class WorldState(NamedTuple):  # what the baselines and the option read of one world's state
    obs: Obs
    steps: jax.Array


def _one_obs(seed=3):
    rng = np.random.default_rng(seed)
    return Obs(rgb=jnp.asarray(rng.integers(0, 255, workspace.IMAGE_SHAPE + (3,)), jnp.uint8),
               height=jnp.asarray(rng.uniform(0, 0.05, workspace.IMAGE_SHAPE), jnp.float32))


def test_evaluate_runs_a_romannet_bc_run_as_the_option_and_the_report_lists_it(
        small, bc_run, tmp_path, monkeypatch, capsys):
    """``experiments.evaluate --checkpoint <romannet-bc run>`` as Pick&Place-only and
    Pick&Place+Random push on the cluttered task: the policy it rolls out is the saved
    GR-ConvNets' (episodes stubbed: the env's compile takes minutes on this CPU; the real
    rollout is ``test_evaluate_romannet_bc_end_to_end``), and its JSON carries the labels of the
    other BC checkpoints, which the report shows on their own rows."""
    from experiments import evaluate, report
    from hclm_jax.env.env import PUSH
    from hclm_jax.training import rollout

    cfg, state = small
    obs = _one_obs()
    x = romannet_option.view(workspace.network_input(obs.rgb, obs.height), cfg.obs_stride)
    p0, p1, rot = romannet_bc.greedy_pick_place(state.params, x, cfg.algo)
    acted = []

    def fake_run_episodes(env, policy, seeds, batch_size, progress_bar=False, params=None, **kw):
        jax.tree_util.tree_map(np.testing.assert_array_equal, params, state.params)
        act = jax.jit(policy)
        acted.append([act(params, jax.random.key(t), WorldState(obs, jnp.int32(t)))[0]
                      for t in (0, 1)])
        n = len(seeds)
        return rollout.RolloutResult(
            seeds=np.asarray(seeds), success=np.arange(n) % 2 == 0, length=np.full(n, 3, np.int32),
            final_progress=np.zeros(n, np.float32), ended_invalid=np.zeros(n, bool), episodes=None,
            wall_s=1.0, env_steps=3 * n)

    monkeypatch.setattr(rollout, "run_episodes", fake_run_episodes)
    out_dir = tmp_path / "evals"
    out_dir.mkdir()
    for policy in ("option", "pp-random-push"):
        out = out_dir / f"{policy}.json"
        assert evaluate.main(["--task", CLUTTERED, "--checkpoint", str(bc_run), "--episodes", "3",
                              "--policy", policy, "--out", str(out)]) == 0
        d = json.loads(out.read_text())
        assert {k: d[k] for k in ("method", "trained_on", "preset", "scale", "clip_weights_used",
                                  "pick_place_option_kind", "policy", "episodes", "step")} == {
            "method": "romannet-bc", "trained_on": CLEAN, "preset": "small", "scale": "smoke",
            "clip_weights_used": False, "pick_place_option_kind": "bc", "policy": policy,
            "episodes": 3, "step": 10}
        assert d["success_rate"] == pytest.approx(2 / 3) and d["mean_length"] == 3.0
        # The pick&place step is the greedy action of the saved nets, mapped to the heightmap.
        pp, second = acted[-1]
        assert int(pp.primitive) == PICK_PLACE and int(pp.rot) == int(rot)
        np.testing.assert_array_equal(pp.p0, romannet_option.env_pixel(p0, cfg.obs_stride))
        np.testing.assert_array_equal(pp.p1, romannet_option.env_pixel(p1, cfg.obs_stride))
        assert int(second.primitive) == (PUSH if policy == "pp-random-push" else PICK_PLACE)
    assert "success rate 0.667" in capsys.readouterr().out
    # The report: each evaluation its own row, named by the policy and the option's method.
    runs = report.collect_runs([out_dir])
    assert sorted(r["method"] for r in runs) == ["pp-only (romannet-bc)",
                                                 "pp-random-push (romannet-bc)"]
    rows = [line for line in report.table_small_scale(runs) if line.startswith(f"| {CLUTTERED} |")]
    assert [line.split(" | ")[1:7] for line in rows] == [
        ["pp-only (romannet-bc)", "small", "bc", "no", "67", "3.00"],
        ["pp-random-push (romannet-bc)", "small", "bc", "no", "67", "3.00"]]
    assert not [line for line in report.table_cluttered(runs) if "| 67 / 3.00 |" in line]


def _err_lines(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.startswith("error:")]


def test_evaluate_and_render_refuse_a_non_option_or_corrupt_checkpoint_in_one_line(
        bc_run, tmp_path, capsys):
    """A RoManNet (all-RL) run is not a pick&place option: exit 2; a romannet-bc run saved with
    other nets than its config says, or with its weights gone, is corrupt: exit 1 (as a corrupt
    Transporter checkpoint); each with one ``error:`` line."""
    import shutil

    from experiments import evaluate, render

    rl = tmp_path / "rl" / "checkpoints"
    rl.mkdir(parents=True)
    (rl / "config.json").write_text(json.dumps({"format_version": checkpoints.FORMAT_VERSION,
                                                "config": {"task": CLUTTERED, "algo": {},
                                                           "num_envs": 1}}))
    args = ["--task", CLUTTERED, "--checkpoint"]
    assert evaluate.main(args + [str(rl.parent)]) == 2
    (err,) = _err_lines(capsys)
    assert "is a 'romannet' run, not a pick&place option trained by BC" in err
    assert "transporter, two-stream, romannet-bc" in err
    with pytest.raises(SystemExit) as e:
        render.main(["--checkpoint", str(rl.parent), "--gif", "--out", str(tmp_path / "r")])
    assert e.value.code == 2 and len(_err_lines(capsys)) == 1
    wide = tmp_path / "wide"
    shutil.copytree(bc_run, wide)
    path = wide / "checkpoints" / "config.json"
    saved = json.loads(path.read_text())
    saved["config"]["network"]["width"] = 3
    path.write_text(json.dumps(saved))
    gone = tmp_path / "gone"
    shutil.copytree(bc_run, gone)
    (step,) = [p for p in (gone / "checkpoints").iterdir() if p.is_dir()]
    shutil.rmtree(step / checkpoints.STATE_DIR)
    # A Transporter run's config still goes to the Transporter's loader (no weights saved yet).
    empty = _write_bc_config(tmp_path / "tr", "transporter", CLEAN)
    for run, message in ((wide, "different network/optimizer"), (gone, "cannot restore"),
                         (empty, "no complete checkpoint")):
        assert evaluate.main(args + [str(run)]) == 1
        (err,) = _err_lines(capsys)
        assert message in err


def test_render_draws_an_episode_of_a_romannet_bc_run(small, bc_run, tmp_path, monkeypatch,
                                                      capsys):
    """``experiments.render --checkpoint <romannet-bc run> --gif``: the frames show the saved
    nets' greedy pick&place (a stub env whose episode ends after one step: its compile would
    take minutes here)."""
    from experiments import render
    from hclm_jax.env import env as env_lib

    cfg, state = small
    obs = _one_obs()

    class EpisodeState(NamedTuple):
        obs: Obs
        done: jax.Array
        success: jax.Array

    class OneStepEnv:
        def __init__(self, task, *a):
            self.task = task

        def reset(self, key):
            return EpisodeState(obs, jnp.zeros((), bool), jnp.zeros((), bool))

        def step(self, s, action):
            return s._replace(done=jnp.ones((), bool), success=action.primitive == PICK_PLACE)

    monkeypatch.setattr(env_lib, "Env", OneStepEnv)
    drawn = []
    real_annotate = render.annotate
    monkeypatch.setattr(render, "annotate",
                        lambda im, a, **kw: drawn.append(a) or real_annotate(im, a, **kw))
    render.main(["--checkpoint", str(bc_run), "--gif", "--out", str(tmp_path / "r")])
    (action,) = drawn
    x = romannet_option.view(workspace.network_input(obs.rgb, obs.height), cfg.obs_stride)
    p0, _, rot = romannet_bc.greedy_pick_place(state.params, x, cfg.algo)
    np.testing.assert_array_equal(action.p0, romannet_option.env_pixel(p0, cfg.obs_stride))
    assert int(action.primitive) == PICK_PLACE and int(action.rot) == int(rot)
    gifs = list((tmp_path / "r").glob(f"{CLEAN}_*_policy.gif"))
    assert len(gifs) == 1 and "(1 steps, success)" in capsys.readouterr().out


def test_report_lists_romannet_bc_runs_as_their_own_bc_rows(tmp_path):
    """romannet-bc results.json (as ``bc_train.run_experiment`` writes them): at paper scale a
    row of the BC table named by its method with its preset and CLIP label, beside a
    two-stream run's; at CPU scale only in the table below paper scale."""
    from experiments import report

    for name, method, preset, scale, rate in (("rb", "romannet-bc", "default", "paper", 0.55),
                                              ("ts", "two-stream", "default", "paper", 0.9),
                                              ("rb-cpu", "romannet-bc", "cpu", "cpu", 0.25)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({
            "task": CLEAN, "method": method, "preset": preset, "scale": scale,
            "test_success_rate": rate, "test_mean_episode_length": 1.5, "test_episodes": 100,
            "clip_weights_used": False, "device": "cpu"}))
    text = report.render(report.collect_runs([tmp_path]), [])
    paper, below = text.split("## Runs below paper scale")
    bc = [line for line in paper.split("## Pick&place options by BC")[1].splitlines()
          if line.startswith(f"| {CLEAN} |")]
    assert len(bc) == 2
    (rb,) = [line for line in bc if line.startswith(f"| {CLEAN} | romannet-bc |")]
    assert "| 100 | 55 |" in rb and "preset default, CLIP no" in rb and "/rb/" in rb
    assert any(line.startswith(f"| {CLEAN} | two-stream | 100 | 90 |") for line in bc)
    assert "rb-cpu" not in paper
    (cpu,) = [line for line in below.splitlines() if "rb-cpu" in line]
    assert cpu.startswith(f"| {CLEAN} | romannet-bc | cpu | - | no | 25 | 1.50 |")


@pytest.mark.slow
def test_evaluate_romannet_bc_end_to_end(bc_run, tmp_path):
    """The CLI in a fresh process on the real env: one Pick&Place+Random push episode of the
    romannet-bc run on the cluttered task (the env's compile: about 7 min on the shared 2-core
    CPU)."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "ev.json"
    ev = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--task", CLUTTERED,
                         "--checkpoint", str(bc_run), "--episodes", "1", "--policy",
                         "pp-random-push", "--out", str(out)], capture_output=True, text=True,
                        timeout=1500, cwd=Path(__file__).parents[1])
    assert ev.returncode == 0, ev.stderr[-3000:]
    d = json.loads(out.read_text())
    assert d["method"] == "romannet-bc" and d["episodes"] == 1 and d["preset"] == "small"
    assert d["clip_weights_used"] is False and 1 <= d["mean_length"] <= 8
