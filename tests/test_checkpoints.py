"""Checkpoints: bit-identical round trip, keep-best retention, clear errors, no overwriting."""
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax.networks.resnet import ResNet43Config
from hclm_jax.networks.transporter import TransporterConfig
from hclm_jax.training import bc_train, bc_update, checkpoints
from hclm_jax.training.checkpoints import CheckpointError, CheckpointManager
from param_init import numpy_variables

TINY_NET = TransporterConfig(resnet=ResNet43Config(width=2), image_shape=(16, 16),
                             place_rotations=4, crop_size=8, pad=4)


def numpy_init(module, key, load_clip=True, seed=0):
    """``bc_train.init_train_state``'s ``init_fn``: Glorot-uniform kernels, zero biases
    (``param_init``), on the module's example inputs."""
    del key, load_clip
    x, p = bc_update._example_inputs(module.config)
    args = (x,) if isinstance(module, bc_train.PickNet) else (x, p)
    return numpy_variables(module, *args, seed=seed, kernels="glorot", unit_norm=False)


def _tiny_state():
    nets = bc_train.make_networks(TINY_NET, 1e-4)
    state = bc_train.init_train_state(nets, jax.random.key(0), init_fn=numpy_init)
    # Non-trivial optimizer state: Adam moments filled with distinct numbers.
    rng = np.random.default_rng(1)
    fill = lambda a: jnp.asarray(rng.normal(size=np.shape(a)), jnp.asarray(a).dtype)
    state = state.replace(pick=state.pick.replace(opt_state=jax.tree_util.tree_map(fill, state.pick.opt_state)),
                          step=jnp.int32(7))
    return nets, state


def _assert_trees_identical(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_round_trip_is_bit_identical_and_outputs_match(tmp_path):
    nets, state = _tiny_state()
    mgr = CheckpointManager(tmp_path / "ck", {"net": TINY_NET})
    mgr.save(7, state, {"eval/success_rate": 0.5})
    restored, meta = CheckpointManager(tmp_path / "ck", {"net": TINY_NET}).restore(
        bc_train.abstract_train_state(nets))
    assert meta["step"] == 7 and meta["metrics"] == {"eval/success_rate": 0.5}
    _assert_trees_identical(state, restored)
    assert int(restored.step) == 7
    x = jax.random.normal(jax.random.key(2), (2, 16, 16, 6))
    pick = jnp.array([[3, 4], [10, 12]])
    for net, vs, args in ((nets.pick, (state.pick, restored.pick), (x,)),
                          (nets.place, (state.place, restored.place), (x, pick))):
        apply = jax.jit(net.apply)
        out = [apply({"params": v.params, **v.extra}, *args) for v in vs]
        np.testing.assert_array_equal(out[0], out[1])
    # The config JSON rebuilds the network config.
    saved = checkpoints.load_config(tmp_path / "ck")
    assert checkpoints.from_jsonable(TransporterConfig, saved["net"]) == TINY_NET


def test_keep_best_and_latest(tmp_path):
    mgr = CheckpointManager(tmp_path, {"a": 1}, metric="eval/success_rate", mode="max")
    tree = {"w": jnp.arange(3.0)}
    for step, success in ((10, 0.5), (20, 0.9), (30, 0.7), (40, 0.9), (50, 0.8)):
        mgr.save(step, jax.tree_util.tree_map(lambda a: a + step, tree), {"eval/success_rate": success})
    # Best 0.9 first reached at step 20 (ties keep the earlier), latest 50; the rest removed.
    assert mgr.steps() == [20, 50]
    assert mgr.best_step() == 20 and mgr.latest_step() == 50
    best, meta = mgr.restore(tree, "best")
    np.testing.assert_array_equal(best["w"], np.arange(3.0) + 20)
    latest, _ = mgr.restore(tree, "latest")
    np.testing.assert_array_equal(latest["w"], np.arange(3.0) + 50)
    # "min" mode and several latest kept.
    mgr = CheckpointManager(tmp_path / "min", {"a": 1}, metric="loss", mode="min", keep_latest=2)
    for step, loss in ((1, 3.0), (2, 1.0), (3, 2.0), (4, 4.0), (5, 5.0)):
        mgr.save(step, tree, {"loss": loss})
    assert mgr.steps() == [2, 4, 5]


def test_also_keep_keeps_each_metrics_best_step(tmp_path):
    """A several-seed run: the best step by the mean and each seed's own best survive pruning."""
    mgr = CheckpointManager(tmp_path, {"a": 1}, metric="eval/success_rate",
                            also_keep=("eval/seed_0/success_rate", "eval/seed_1/success_rate"))
    tree = {"w": jnp.zeros(2)}
    for step, s0, s1 in ((10, 0.9, 0.1), (20, 0.6, 0.8), (30, 0.2, 0.9), (40, 0.5, 0.5),
                         (50, 0.1, 0.2)):
        mgr.save(step, tree, {"eval/success_rate": (s0 + s1) / 2, "eval/seed_0/success_rate": s0,
                              "eval/seed_1/success_rate": s1})
    assert mgr.steps() == [10, 20, 30, 50]  # seed 0's best, the mean's, seed 1's, the latest
    assert mgr.best_step() == 20
    assert mgr.best_step("eval/seed_0/success_rate") == 10
    assert mgr.best_step("eval/seed_1/success_rate") == 30
    assert mgr.best_step("eval/no_such_metric") == 50  # never validated: the latest



def test_relative_directory_saves_and_restores(tmp_path, monkeypatch):
    """A run directory given relative to the working directory (the CLI default runs/TASK-METHOD):
    orbax itself refuses relative paths."""
    monkeypatch.chdir(tmp_path)
    tree = {"w": jnp.arange(3.0)}
    mgr = CheckpointManager("runs/task-method/checkpoints", {"a": 1})
    mgr.save(5, tree, {"eval/success_rate": 1.0})
    assert (tmp_path / "runs/task-method/checkpoints").is_dir()
    restored, meta = CheckpointManager("runs/task-method/checkpoints").restore(tree, "best")
    assert meta["step"] == 5
    np.testing.assert_array_equal(restored["w"], np.arange(3.0))

def test_missing_corrupt_and_mismatched_checkpoints_fail_clearly(tmp_path):
    tree = {"w": jnp.arange(4.0)}
    with pytest.raises(CheckpointError, match="no checkpoint directory"):
        CheckpointManager(tmp_path / "nothing")  # reading a config that is not there
    with pytest.raises(CheckpointError, match="no checkpoint directory"):
        checkpoints.load_config(tmp_path / "nothing")
    mgr = CheckpointManager(tmp_path / "ck", {"width": 2}, keep_latest=5)
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        mgr.restore(tree)
    mgr.save(1, tree)
    # Never overwrite: the same step again is refused and the first stays intact.
    with pytest.raises(CheckpointError, match="already exists"):
        mgr.save(1, {"w": jnp.zeros(4)})
    np.testing.assert_array_equal(mgr.restore(tree)[0]["w"], np.arange(4.0))
    # A different config in the same directory is refused, naming the difference.
    with pytest.raises(CheckpointError, match="width: 2 vs 3"):
        CheckpointManager(tmp_path / "ck", {"width": 3})
    assert json.loads((tmp_path / "ck" / "config.json").read_text())["config"] == {"width": 2}
    # Wrong structure of the target.
    with pytest.raises(CheckpointError, match="cannot restore"):
        mgr.restore({"w": jnp.zeros(5)})
    # Incomplete (killed while saving): no meta.json -> ignored, and refused by number.
    mgr.save(2, tree)
    (tmp_path / "ck" / "step_00000002" / "meta.json").unlink()
    assert mgr.steps() == [1]
    with pytest.raises(CheckpointError, match="incomplete"):
        mgr.restore(tree, 2)
    # Corrupt state files.
    mgr.save(3, tree)
    state_dir = tmp_path / "ck" / "step_00000003" / "state"
    for p in state_dir.iterdir():
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot restore"):
        mgr.restore(tree, 3)
    # A corrupt config.json.
    (tmp_path / "ck" / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt"):
        checkpoints.load_config(tmp_path / "ck")



def test_resume_item_keeps_zero_size_leaves_and_lives_at_the_newest_step_only(tmp_path):
    """What only continuing a run needs (an HCLM run's replay and worlds, with the zero-size
    arrays of an MJX state, which orbax refuses to write) round-trips; older steps drop it."""
    rng = np.random.default_rng(0)
    carry = {"worlds": {"act": np.zeros((2, 0), np.float32), "qpos": rng.normal(size=(2, 5))},
             "sums": np.array([1.5, 2.0]), "ok": jnp.array([True, False])}
    target = jax.tree_util.tree_map(
        lambda a: jax.ShapeDtypeStruct(np.shape(a), np.asarray(a).dtype), carry)
    mgr = CheckpointManager(tmp_path / "ck", {"a": 1})
    mgr.save(1, {"w": jnp.arange(2.0)}, {"eval/success_rate": 1.0}, resume=carry)
    assert mgr.has_resume(1) and not mgr.has_resume(7)
    back = mgr.restore_resume(target)
    _assert_trees_identical(back, carry)
    assert back["worlds"]["act"].shape == (2, 0) and back["sums"].dtype == np.float64
    mgr.save(2, {"w": jnp.arange(2.0)}, {"eval/success_rate": 0.0}, resume=carry)
    assert mgr.steps() == [1, 2]  # 1 is the best, 2 the latest
    assert mgr.has_resume("latest") and not mgr.has_resume("best")
    with pytest.raises(CheckpointError, match="no resume item"):
        mgr.restore_resume(target, 1)
    mgr.save(3, {"w": jnp.arange(2.0)})  # without one
    assert not mgr.has_resume("latest") and mgr.steps() == [1, 3]


def test_after_a_failed_restore_only_closed_loop_callbacks_are_dropped(monkeypatch):
    """Issue 15: a checkpoint with corrupt data chunks (a cpu-preset BC run, every chunk file of
    one step flipped) printed the error and then ~1 300 ``RuntimeError: Event loop is closed``
    tracebacks through ``sys.unraisablehook``, from orbax's reads still running when the failure
    closed their asyncio loop. After a failed restore those, and only those, are dropped."""
    import sys
    import types

    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(str(u.exc_value)))
    checkpoints._drop_closed_loop_callbacks()
    checkpoints._drop_closed_loop_callbacks()  # idempotent: one wrapper, not a chain
    assert getattr(sys.unraisablehook, "_drops_closed_loop", False)
    unraisable = lambda e: types.SimpleNamespace(exc_value=e, exc_type=type(e), exc_traceback=None,
                                                 err_msg=None, object=None)
    sys.unraisablehook(unraisable(RuntimeError("Event loop is closed")))
    sys.unraisablehook(unraisable(RuntimeError("something else")))
    sys.unraisablehook(unraisable(ValueError("Event loop is closed")))
    assert seen == ["something else", "Event loop is closed"]
