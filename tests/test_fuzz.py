"""experiments.fuzz: a CI-sized run is clean, and each check fires on a broken state."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import fuzz
from hclm_jax.env import env as E
from hclm_jax.env import tasks

TASK = "block-insertion"


def test_a_short_run_is_clean():
    row = fuzz.fuzz_task(TASK, primitives=4, batch=2, seed=0, ray_every=1)
    assert row["primitives"] == 4 and row["ray_checks"] == 2
    assert not row["failed"], row
    assert all(row[k] == 0 for k in fuzz.FAILURES)


def test_checks_fire_on_broken_states():
    env = E.Env(tasks.make(TASK))
    state = E.BatchedEnv(env).reset(jax.random.split(jax.random.PRNGKey(0), 2))
    checks = fuzz._checks(env, 0.01)
    clean = jax.tree.map(np.asarray, checks(state))
    assert not clean["nonfinite"].any() and clean["fell_through"].sum() == 0
    d = state.pstate.data
    block = int(env.scene.ids.body[env.task.targets[0]])
    xpos = d.xpos.at[0, block, 2].set(-0.5)  # world 0: the block below the table
    qvel = d.qvel.at[1, 0].set(jnp.nan)  # world 1: a NaN velocity
    broken = state.replace(pstate=state.pstate.replace(data=d.replace(xpos=xpos, qvel=qvel)))
    c = jax.tree.map(np.asarray, checks(broken))
    assert list(c["fell_through"]) == [1, 0]
    assert list(c["nonfinite"]) == [False, True]


def test_unknown_task_is_refused(capsys):
    with pytest.raises(SystemExit) as e:
        fuzz.main(["--tasks", "no-such-task"])
    assert e.value.code == 2 and "unknown task(s) no-such-task" in capsys.readouterr().err
