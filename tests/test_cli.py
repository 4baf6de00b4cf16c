"""Bad command-line input: one clear line, a non-zero exit, before any work, no files left."""
import numpy as np
import pytest

from experiments import train


@pytest.mark.parametrize("kind", ["missing", "random-npz", "not-npz"])
def test_bad_clip_weights_are_refused_up_front(kind, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "w.npz"
    if kind == "random-npz":
        np.savez(path, a=np.zeros(3))
    elif kind == "not-npz":
        path.write_bytes(b"not a zip file")
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--task", "block-insertion", "--method", "two-stream", "--preset", "small",
                          "--clip-weights", str(path), "--run-dir", str(tmp_path / "run")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--clip-weights:" in err and "leave out --clip-weights" in err
    assert {"missing": "not found", "random-npz": "lack 275 of the 275",
            "not-npz": "not a readable .npz"}[kind] in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if kind == "missing" else ["w.npz"])


def test_clip_weights_with_the_transporter_are_refused(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--task", "block-insertion", "--method", "transporter",
                          "--clip-weights", "x.npz"])
    assert "applies to --method two-stream" in capsys.readouterr().err


def test_building_a_scene_prints_no_warning_the_user_cannot_act_on(capfd):
    """MuJoCo's empty-prefix warning (the UR5e is attached unprefixed on purpose) is dropped,
    from both its Python warning and its C callback; other MuJoCo warnings still pass. A task
    with its own physics step (packing-boxes: 2.5 ms) gets no attach-conflict warning either."""
    import warnings

    import mujoco

    from hclm_jax.env import scene, tasks
    from hclm_jax.env.env import Env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any Python warning fails the test
        Env(tasks.make("block-insertion"))
        assert Env(tasks.make("packing-boxes")).scene.mj_model.opt.timestep == 0.0025
    out, err = capfd.readouterr()
    assert "WARNING" not in out + err and "prefix" not in out + err
    seen = []
    mujoco.set_mju_user_warning(seen.append)
    try:
        with scene._no_empty_prefix_warning():
            handler = mujoco.get_mju_user_warning()  # what MuJoCo's C warnings now call
            handler(scene._EMPTY_PREFIX + " may prevent ...")
            handler("something else")
    finally:
        mujoco.set_mju_user_warning(None)
    assert seen == ["something else"]


def test_a_broken_dataset_is_one_line_and_leaves_no_run_directory(tmp_path, capsys):
    bad = tmp_path / "data" / "block-insertion-2"
    bad.mkdir(parents=True)
    (bad / "episode_0.npz").write_bytes(b"not a dataset")
    run_dir = tmp_path / "runs" / "bi"
    rc = train.main(["--task", "block-insertion", "--preset", "small", "--data-dir",
                     str(tmp_path / "data"), "--run-dir", str(run_dir), "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "is not a complete hclm-demos dataset" in err and "Traceback" not in err
    assert not run_dir.exists() and not (tmp_path / "runs").exists()
    assert (bad / "episode_0.npz").read_bytes() == b"not a dataset"  # nothing written is lost


def test_any_step_budget_and_validation_period_are_accepted():
    """``--steps 2 --eval-every 2`` on the small preset (log_every 10) used to fail in
    TrainConfig's check before the CLI could fix the chunking; the preset now keeps it valid."""
    args = train.parse_args(["--task", "block-insertion", "--preset", "small", "--steps", "2",
                             "--eval-every", "2"])
    cfg = train._bc_config(args)
    assert (cfg.steps, cfg.eval_every, cfg.log_every) == (2, 2, 2)
    args = train.parse_args(["--task", "block-insertion", "--preset", "cpu", "--steps", "600"])
    cfg = train._bc_config(args)
    assert (cfg.steps, cfg.eval_every, cfg.log_every) == (600, 500, 100)


def test_seeds_reach_the_hclm_config_and_are_checked(capsys):
    """``--seeds`` of an HRL method becomes ``HCLMConfig.seeds`` (issue 16 item 2); one seed is
    the one-seed run of it; RoManNet (all RL) refuses it with the methods that take it."""
    base = ["--task", "cluttered-place-red-in-green", "--preset", "small"]
    args = train.parse_args(base + ["--seeds", "4,2"])
    cfg = train._hrl_config(args, "checkpoint")
    assert cfg.seeds == (4, 2) and cfg.run_seeds == (4, 2)
    one = train._hrl_config(train.parse_args(base + ["--seeds", "7"]), "checkpoint")
    assert one.seeds == () and one.seed == 7
    for bad in (["--seeds", "1,1"], ["--seeds", "1,2", "--seed", "3"],
                ["--seeds", "0,1", "--method", "romannet"]):
        with pytest.raises(SystemExit):
            train.parse_args(base + bad)
        assert "--seed" in capsys.readouterr().err


@pytest.mark.parametrize("task,count,message", [
    ("cluttered-place-red-in-green", "99", "--n-additional must be 6..16 grey cubes"),
    ("cluttered-place-red-in-green", "5", "--n-additional must be 6..16 grey cubes"),
    ("place-red-in-green", "8", "pass cluttered-place-red-in-green or leave --n-additional out"),
])
def test_evaluate_refuses_a_bad_cube_count_while_parsing(task, count, message, tmp_path, capsys):
    """``experiments.evaluate --n-additional`` outside the paper's 6..16, or on a clean task, is
    one usage line (exit 2) before any checkpoint is read, for every kind of run."""
    from experiments import evaluate

    with pytest.raises(SystemExit) as e:
        evaluate.parse_args(["--task", task, "--checkpoint", str(tmp_path / "none"),
                             "--n-additional", count])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
