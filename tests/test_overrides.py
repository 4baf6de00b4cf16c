"""Dotted ``--set KEY=VALUE`` overrides of the typed configs (``hclm_jax.overrides``)."""
import pytest

from experiments import train
from hclm_jax import overrides
from hclm_jax.training import bc_train, hrl_train


@pytest.fixture(scope="module")
def hclm_cfg():
    return hrl_train.preset_config("cpu", "some/option")


def test_nested_fields_of_every_type(hclm_cfg):
    cfg = overrides.apply(hclm_cfg, [
        "train.hrl.learning_rate=3e-4",          # float
        "train.hrl.replay.batch_size=8",         # int, two sections down
        "train.hrl.use_tsus=false",              # bool
        "train.hrl.high_level=alternating",      # str
        "train.hrl.seq.normalisation=paper",     # Literal
        "time_budget_s=90",                      # float from an int literal
        "pick_place_checkpoint=none",            # str | None
    ])
    hrl = cfg.train.hrl
    assert hrl.learning_rate == 3e-4 and hrl.replay.batch_size == 8 and hrl.use_tsus is False
    assert hrl.high_level == "alternating" and hrl.seq.normalisation == "paper"
    assert cfg.time_budget_s == 90.0 and cfg.pick_place_checkpoint is None
    # Everything else is the preset's; the input is unchanged (frozen dataclasses).
    assert hrl.gamma == hclm_cfg.train.hrl.gamma and cfg.num_envs == hclm_cfg.num_envs
    assert hclm_cfg.train.hrl.learning_rate != 3e-4
    # Later settings win.
    assert overrides.apply(hclm_cfg, ["seed=1", "seed=2"]).seed == 2


def test_tuples_and_bc_config():
    cfg = bc_train.preset_config("small", "block-insertion", "two-stream")
    out = overrides.apply(cfg, ["bc.learning_rate=1e-3", "steps=40"])
    assert out.bc.learning_rate == 1e-3 and out.steps == 40
    hc = hrl_train.preset_config("small")
    out = overrides.apply(hc, ["train.dlan.image_shape=80,40"])
    assert out.train.dlan.image_shape == (80, 40)
    assert "train.hrl.replay.batch_size" in overrides.field_paths(hc)


@pytest.mark.parametrize("setting, message", [
    ("train.hrl.learnin_rate=1e-4", "unknown config field 'train.hrl.learnin_rate'.*train.hrl.learning_rate"),
    ("train.hrl.replay.batch_size=eight", "batch_size: 'eight' is not an int"),
    ("train.hrl.use_tsus=maybe", "not a bool"),
    ("train.hrl.seq.normalisation=other", "not one of peak1, paper"),
    ("train.hrl=3", "is a config section, not a value"),
    ("seed.x=3", "seed is a value, not a config section"),
    ("train.hrl.learning_rate", "write KEY=VALUE"),
    ("train.hrl.gamma=1.5", "gamma=1.5: .*gamma"),  # the config's own check runs
])
def test_bad_settings_name_the_key(hclm_cfg, setting, message):
    with pytest.raises(overrides.OverrideError, match=message):
        overrides.apply(hclm_cfg, [setting])


def test_cli_refuses_a_bad_setting_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--task", "block-insertion", "--preset", "small", "--run-dir",
                          str(tmp_path / "run"), "--set", "bc.learning_rat=1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--set: unknown config field 'bc.learning_rat'" in err and "bc.learning_rate" in err
    assert not (tmp_path / "run").exists()


def test_cli_setting_reaches_the_run_config():
    args = train.parse_args(["--task", "cluttered-block-insertion", "--preset", "small",
                             "--set", "train.hrl.gamma=0.7", "--learning-rate", "1e-3"])
    cfg = train._hrl_config(args, None)
    assert cfg.train.hrl.gamma == 0.7 and cfg.train.hrl.learning_rate == 1e-3
    assert cfg.task_settings == ()
    args = train.parse_args(["--task", "cluttered-block-insertion", "--preset", "small",
                             "--set", "task.clutter.layout=pile", "--set", "seed=2"])
    cfg = train._hrl_config(args, None)  # task.* settings go to the run's task
    assert cfg.task_settings == ("task.clutter.layout=pile",) and cfg.seed == 2
    args = train.parse_args(["--task", "block-insertion", "--method", "transporter",
                             "--preset", "small", "--set", "bc.learning_rate=2e-4"])
    assert train._bc_config(args).bc.learning_rate == 2e-4


def test_cli_lists_the_keys(capsys):
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--task", "cluttered-block-insertion", "--preset", "cpu",
                          "--list-settings"])
    assert e.value.code == 0
    keys = capsys.readouterr().out.split()
    assert "train.hrl.replay.batch_size" in keys and "num_envs" in keys
    assert "task.clutter.layout" in keys and not any(k.startswith("task_settings") for k in keys)


def test_roots_of_several_configs():
    """A mapping of named roots (the env CLIs' task.* / env.* / scene.*)."""
    from hclm_jax.env import tasks
    from hclm_jax.env.env import EnvConfig

    roots = {"task": tasks.default_config("cluttered-block-insertion"), "env": EnvConfig()}
    out = overrides.apply(roots, ["task.clutter.n_additional=9", "env.push_reward_weight=0.5",
                                  "env.primitive.push_length=0.12"])
    assert out["task"].clutter.n_additional == 9 and out["env"].push_reward_weight == 0.5
    assert out["env"].primitive.push_length == 0.12 and out["task"].pos_eps == roots["task"].pos_eps
    assert roots["task"].clutter.n_additional == 6  # the input is unchanged
    keys = overrides.field_paths(roots)
    assert "task.clutter.n_additional" in keys and "env.primitive.settle_steps" in keys
    for setting, message in [("tsk.pos_eps=1", r"unknown config root 'tsk'.*task\.\*, env\.\*"),
                             ("task=1", "task is a config section, not a value.*task.pos_eps"),
                             ("task.pos_ep=1", "unknown config field 'task.pos_ep'.*task.pos_eps"),
                             ("env.success_threshold=2",
                              r"EnvConfig.success_threshold must be in \[0, 1\], got 2.0")]:
        with pytest.raises(overrides.OverrideError, match=message):
            overrides.apply(roots, [setting])


# Per CLI: arguments that reach the settings check, a key --list-settings must print, a key it
# must not print (a task.* key not every given task has), a bad --set and its message.
CLI_SETTINGS = {
    "evaluate": (["--task", "cluttered-block-insertion", "--checkpoint", "no-such-run"],
                 "task.clutter.n_additional", "task.zone_min", "task.pos_ep=0.02",
                 "--set: unknown config field 'task.pos_ep' (BlockInsertionConfig has: "),
    "collect_demos": (["--task", "place-red-in-green", "--episodes", "1", "--out", "demos"],
                      "task.max_bowls", "task.yaw_bins", "task.max_bowls=9",
                      "--set: task.max_bowls=9: PlaceRedInGreenConfig.max_bowls must be in [1, 4], got 9"),
    "fuzz": (["--tasks", "block-insertion,packing-boxes", "--out", "fuzz.jsonl"],
             "task.clutter.n_additional", "task.pos_eps", "task.pos_eps=0.02",
             "--set: task packing-boxes: unknown config field 'task.pos_eps'"),
    "render": (["--task", "blocks", "--out", "pictures"], "env.primitive.push_length",
               "task.max_steps", "task.max_steps=3", "--set: unknown config root 'task'"),
    "bench": (["--what", "oracle", "--tasks", "block-stacking", "--out", "bench.jsonl"],
              "task.z_eps", "task.max_bowls", "scene.timestep=fast",
              "--set: scene.timestep: 'fast' is not a float"),
}


def _cli(name, args, cwd):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "JAX_LOG_COMPILES": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
    return subprocess.run([sys.executable, "-m", f"experiments.{name}", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("name", sorted(CLI_SETTINGS))
def test_every_env_cli_lists_and_checks_its_settings(name, tmp_path):
    """--list-settings prints the task.* / env.* / scene.* keys; a bad --set is one line and
    exit 2; neither compiles anything (JAX_LOG_COMPILES would log it) nor writes a file."""
    args, listed, unlisted, bad, message = CLI_SETTINGS[name]
    out = _cli(name, [*args, "--list-settings"], tmp_path)
    assert out.returncode == 0, out.stderr
    keys = out.stdout.split()
    assert listed in keys and unlisted not in keys
    assert "env.push_reward_weight" in keys and "scene.timestep" in keys
    err = _cli(name, [*args, "--set", bad], tmp_path)
    assert err.returncode == 2 and message in err.stderr.strip().splitlines()[-1], err.stderr
    assert "Traceback" not in err.stderr
    assert "Compiling" not in out.stderr + err.stderr
    assert list(tmp_path.iterdir()) == []


def test_settings_are_refused_where_they_cannot_apply(capsys):
    from experiments import bench, render

    with pytest.raises(SystemExit) as e:
        bench.main(["--what", "train", "--set", "env.push_reward_weight=0.5"])
    assert e.value.code == 2 and "--what env and oracle" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        render.main(["--task", "block-insertion", "--checkpoint", "run", "--gif", "--list-settings"])
    assert e.value.code == 2 and "a --checkpoint episode runs the run's own settings" in capsys.readouterr().err
