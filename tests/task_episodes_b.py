"""Oracle episodes of stack-block-pyramid, block-stacking and packing-boxes (clean and cluttered),
shared by ``tests/test_tasks_b*.py``, one file per task: in one file the three tasks' episodes
took 41 minutes of one test worker (11, 11 and 17; session 13, clean-clone suite on the shared
2-core CPU), the longest file of the suite, which with one file per worker bounded its wall time.

Compile budget: one batched env (B = 10) per clean task, whose reset/step also serve the
cluttered comparison's clean side, and one batched env (B = 2) per cluttered task.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax import workspace as ws
from hclm_jax.env import env as E
from hclm_jax.env import tasks
from hclm_jax.env.tasks import clutter

CLEAN = ("stack-block-pyramid", "block-stacking", "packing-boxes")
N_EPISODES = 10
N_CLUTTERED = 2
SEED = 0


def _keys(n):
    return jax.random.split(jax.random.PRNGKey(SEED), N_EPISODES)[:n]


def _as_dict(a):
    # OracleAction is a plain dataclass, not a pytree: return its fields.
    return {"p0": a.p0, "p1": a.p1, "rot": a.rot, "valid": a.valid}


class Rollout:
    """A batched env of a task with its jitted oracle."""

    def __init__(self, name, batch):
        self.task = tasks.make(name)
        self.env = E.Env(self.task)
        self.benv = E.BatchedEnv(self.env)
        env = self.env
        self.oracle = jax.jit(jax.vmap(lambda k, s: _as_dict(
            env.task.oracle(k, env.scene, s.pstate, s.fields, s.obs, s.goal))))
        self.state0 = self.benv.reset(_keys(batch))

    def visible_target_pixels(self, state):
        seg = np.asarray(state.obs.segmentation)
        return np.stack([(seg == t).sum(axis=(1, 2)) for t in self.task.targets], 1)  # [B, T]

    def run_oracle(self):
        """Oracle episodes to done or max steps; an invalid oracle action fails the episode.

        Returns (success [B] bool, steps [B] int, the final state)."""
        st = self.state0
        b = st.progress.shape[0]
        success = np.zeros(b, bool)
        finished = np.zeros(b, bool)
        steps = np.zeros(b, int)
        for t in range(self.task.max_steps):
            act = self.oracle(jax.random.split(jax.random.PRNGKey(t), b), st)
            valid = np.asarray(act["valid"])
            finished |= ~valid  # "no visible target": the episode fails
            if finished.all():
                break
            st = self.benv.step(st, E.Action.make(np.full(b, E.PICK_PLACE), act["p0"], act["p1"], act["rot"]))
            done = np.asarray(st.done) & ~finished
            success |= done & np.asarray(st.success)
            steps[done] = t + 1
            finished |= done
            if finished.all():
                break
        return success, steps, st


_ROLLOUTS = {}


def rollout(name):
    if name not in _ROLLOUTS:
        clean = name in CLEAN
        _ROLLOUTS[name] = Rollout(name, N_EPISODES if clean else N_CLUTTERED)
    return _ROLLOUTS[name]


def tests_for(name, cluttered_slow=False):
    """A task file's episode tests of ``name`` and its module fixture that drops the cached
    rollouts at the end of the file: ``test_clean_oracle_succeeds,
    test_cluttered_version_occludes_targets, _free_rollouts = tests_for(NAME)``.

    ``cluttered_slow`` puts the cluttered test under the ``slow`` marker: the clutter code is
    shared by every task, so the fast suite checks it on stack-block-pyramid (Table V's task)
    and leaves the other two, each a cluttered scene's compile of about 2 min, to ``-m slow``
    (CI time, session 24)."""
    def test_clean_oracle_succeeds():
        check_clean_oracle_succeeds(name)

    def test_cluttered_version_occludes_targets():
        check_cluttered_version_occludes_targets(name)

    if cluttered_slow:
        test_cluttered_version_occludes_targets = pytest.mark.slow(
            test_cluttered_version_occludes_targets)

    @pytest.fixture(scope="module", autouse=True)
    def free_rollouts():
        yield
        _ROLLOUTS.clear()

    return test_clean_oracle_succeeds, test_cluttered_version_occludes_targets, free_rollouts



# -- the checks each task's file runs --------------------------------------------------------

def check_clean_oracle_succeeds(name):
    """The clean task's reset (shapes, visible targets) and its oracle's episodes (>= 9 of 10
    solved, every blown-up world flagged)."""
    r = rollout(name)
    st0 = r.state0
    assert st0.obs.rgb.shape == (N_EPISODES, 320, 160, 3) and st0.obs.rgb.dtype == jnp.uint8
    assert st0.obs.height.shape == (N_EPISODES, 320, 160)
    assert not np.asarray(st0.done).any() and (np.asarray(st0.progress) < 0.99).all()
    # Every placed target is visible at reset in the clean version, inside the right half.
    xy = np.asarray(st0.pstate.data.xpos)[:, r.env.scene.ids.body[r.task.targets], :2]
    placed = np.asarray(ws.xy_in_workspace(xy[..., 0], xy[..., 1]))  # the rest is parked
    assert placed.any(axis=1).all() and (xy[..., 1][placed] < 0).all()
    assert (r.visible_target_pixels(st0)[placed] > 0).all()
    success, steps, st = r.run_oracle()
    print(f"{name}: oracle success {success.sum()}/{len(success)}, steps {steps.tolist()}")
    assert success.sum() >= 9, (name, success, steps, np.asarray(st.progress))
    finite = np.isfinite(np.asarray(st.pstate.data.qpos)).all(axis=1)
    # Every world that blew up is flagged. Issue 15: at a 5 ms step one packing-boxes world of
    # the ten blew up after its episode on some machines (9/10 solved); at its 2.5 ms step
    # (session 12) all ten solved and ended finite here, and 1024 fuzzed primitives of both
    # versions never blew up. The allowance of one flagged world stays until CI machines agree.
    assert (finite | np.asarray(st.info["physics_failed"])).all(), (name, finite)
    assert (~finite).sum() <= (1 if name == "packing-boxes" else 0), (name, finite)


def check_cluttered_version_occludes_targets(name):
    """The cluttered version's reset occludes the targets the clean one shows (same seeds), the
    cubes render grey, and one oracle step runs finite and picks a visible target."""
    clean = rollout(name)
    r = rollout("cluttered-" + name)
    st = r.state0
    assert st.obs.rgb.shape == (N_CLUTTERED, 320, 160, 3)
    assert np.isfinite(np.asarray(st.obs.height)).all()
    # Same seed, same target layout: the grey cubes cover some of the targets.
    vis_clean = clean.visible_target_pixels(clean.state0)[:N_CLUTTERED]
    vis_clut = r.visible_target_pixels(st)
    assert (vis_clut.sum(1) < vis_clean.sum(1)).all(), (vis_clean, vis_clut)
    grey = np.round(np.array(clutter.GREY_RGBA[:3]) * 255).astype(np.uint8)
    seg = np.asarray(st.obs.segmentation)
    clutter_px = np.isin(seg, r.task.clutter)
    assert clutter_px.any() and (np.asarray(st.obs.rgb)[clutter_px] == grey).all()
    # The oracle acts on what it sees, and a step runs under jit.
    act = r.oracle(jax.random.split(jax.random.PRNGKey(0), N_CLUTTERED), st)
    st2 = r.benv.step(st, E.Action.make(np.full(N_CLUTTERED, E.PICK_PLACE), act["p0"], act["p1"], act["rot"]))
    assert np.isfinite(np.asarray(st2.pstate.data.qpos)).all()
    assert np.asarray(st2.steps).tolist() == [1] * N_CLUTTERED
    assert not np.asarray(st2.info["physics_failed"]).any()
    seg_p0 = seg[np.arange(N_CLUTTERED), np.asarray(act["p0"])[:, 0], np.asarray(act["p0"])[:, 1]]
    valid = np.asarray(act["valid"])
    assert np.isin(seg_p0[valid], r.task.targets).all()  # picks land on a visible target
