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
