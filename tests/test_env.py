"""Simulator behaviour: suction pick and place, pushes, determinism, robustness, action checks.

One scene (16 loose blocks and one static pad) and one compiled reset/step serve every test.
"""
import dataclasses

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from hclm_jax import workspace as ws
from hclm_jax.env import env as E
from hclm_jax.env import kinematics, physics, primitives, suction
from hclm_jax.env import layout as L
from hclm_jax.env.task import BlocksTask

BLOCK_Z = 0.0201


class _TestTask(BlocksTask):
    def __init__(self):
        super().__init__(n_blocks=16)
        # The last object is a free block: a pick on bare table must not weld it (regression).
        self.pool = (("stacking_base", 1), ("block", 16))

    def failed(self, scene, pstate, goal):
        # B0 plays the target: the task fails once it leaves the workspace.
        from hclm_jax.env.task import free_objects_left_workspace
        return free_objects_left_workspace(scene, pstate, [B0])


@pytest.fixture(scope="module")
def sim():
    env = E.Env(_TestTask())
    return env, jax.jit(env.reset_to), jax.jit(env.step)


def _layout(env, poses):
    base = L.parked_layout(env.scene)
    pos, quat = np.array(base.pos), np.array(base.quat)
    for i, (x, y, z, yaw) in poses.items():
        pos[i] = (x, y, z)
        quat[i] = np.asarray(L.yaw_quat(yaw))
    return L.Layout(pos=jnp.asarray(pos), quat=jnp.asarray(quat))


def _px(x, y):
    u, v = ws.xy_to_pixel(x, y)
    return int(u), int(v)


def _pose(env, state, obj):
    d = state.pstate.data
    p = np.asarray(d.xpos[env.scene.ids.body[obj]])
    q = np.asarray(d.xquat[env.scene.ids.body[obj]])
    return p, 2 * np.arctan2(q[3], q[0])


def _angle_diff(a, b, period=2 * np.pi):
    return abs((a - b + period / 2) % period - period / 2)


PAD, B0, B1 = 0, 1, 2  # object indices: the static pad, then blocks
LAST = 16  # the last block of the pool


def test_pick_lifts_and_place_lands_on_commanded_pose(sim):
    env, reset_to, step = sim
    yaw0 = 0.3
    st = reset_to(_layout(env, {B0: (0.45, 0.1, BLOCK_Z, yaw0), PAD: (0.6, -0.25, 0.0, 0.0)}))
    target = _px(0.55, -0.05)
    st2 = step(st, E.Action.make(E.PICK_PLACE, _px(0.45, 0.1), target, 9))  # +90 degrees
    info = {k: np.asarray(v) for k, v in st2.info.items()}
    assert info["picked"] and info["placed"] and int(info["held_object"]) == B0
    assert info["lift_height"] >= 0.05
    p, yaw = _pose(env, st2, B0)
    tx, ty = ws.pixel_to_xy(*target)
    assert np.hypot(p[0] - tx, p[1] - ty) < 0.01
    # A cube is 90-degree symmetric, but the commanded turn is 90 degrees exactly, so compare
    # modulo the full turn against yaw0 + 90 degrees.
    assert np.degrees(_angle_diff(yaw, yaw0 + np.pi / 2)) < 10
    # Released and resting flat on the table.
    assert abs(p[2] - 0.02) < 0.003
    assert not bool(st2.pstate.data.eq_active.any())
    # The heightmap shows the block at its new place and not at the old one.
    u, v = _px(p[0], p[1])
    assert int(st2.obs.segmentation[u, v]) == B0
    assert abs(float(st2.obs.height[u, v]) - 0.04) < 0.003
    u0, v0 = _px(0.45, 0.1)
    assert int(st2.obs.segmentation[u0, v0]) == -1


def test_pick_on_bare_table_or_static_object_holds_nothing(sim):
    env, reset_to, step = sim
    st = reset_to(_layout(env, {B0: (0.45, 0.1, BLOCK_Z, 0.0), PAD: (0.6, -0.25, 0.0, 0.0),
                                LAST: (0.7, 0.4, BLOCK_Z, 0.0)}))
    for p0 in (_px(0.35, -0.3), _px(0.6, -0.25)):  # bare table, then the static pad
        st2 = step(st, E.Action.make(E.PICK_PLACE, p0, _px(0.5, 0.2), 0))
        assert not bool(st2.info["picked"])
        assert int(st2.info["held_object"]) == -1
        for obj in (B0, LAST):
            np.testing.assert_allclose(_pose(env, st2, obj)[0], _pose(env, st, obj)[0], atol=2e-3)


def test_push_slides_a_lone_block_along_the_push(sim):
    env, reset_to, step = sim
    bx, by, k = 0.5, 0.0, 1  # bin 1 of 12 = 30 degrees
    theta = ws.bin_to_angle(k, ws.PUSH_ROTATIONS)
    st = reset_to(_layout(env, {B0: (bx, by, BLOCK_Z, 0.0)}))
    start = _px(bx - 0.05 * np.cos(theta), by - 0.05 * np.sin(theta))
    st2 = step(st, E.Action.make(E.PUSH, start, (0, 0), k))
    p, _ = _pose(env, st2, B0)
    moved = p[:2] - np.array([bx, by])
    assert np.linalg.norm(moved) >= 0.08
    assert np.degrees(_angle_diff(np.arctan2(moved[1], moved[0]), theta)) < 20
    assert abs(p[2] - 0.02) < 0.003


def test_push_through_a_stack_lowers_the_top_block(sim):
    env, reset_to, step = sim
    st = reset_to(_layout(env, {B0: (0.5, 0.0, BLOCK_Z, 0.0), B1: (0.5, 0.0, 3 * BLOCK_Z - 0.0001, 0.0)}))
    assert _pose(env, st, B1)[0][2] > 0.055
    st2 = step(st, E.Action.make(E.PUSH, _px(0.45, 0.0), (0, 0), 0))
    assert bool(st2.info["lowered"])
    assert _pose(env, st2, B1)[0][2] < 0.03
    # STP reward: progress did not fall and the push lowered an object -> W(push) = 0.75.
    assert float(st2.reward) == pytest.approx(0.75)


def test_push_that_shoves_the_target_off_the_workspace_is_penalised(sim):
    """It lowers the block (it falls off the table), but it fails the task: the reward is
    ``EnvConfig.task_failure_reward``, not W(push), and the episode ends."""
    env, reset_to, step = sim
    st = reset_to(_layout(env, {B0: (0.72, 0.0, BLOCK_Z, 0.0)}))
    assert not bool(st.done)
    st2 = step(st, E.Action.make(E.PUSH, _px(0.66, 0.0), (0, 0), 0))  # +x, towards the edge
    assert _pose(env, st2, B0)[0][0] > ws.X_BOUNDS[1]
    assert bool(st2.info["task_failed"]) and bool(st2.done) and not bool(st2.success)
    assert not bool(st2.info["action_succeeded"])
    assert float(st2.reward) == pytest.approx(env.config.task_failure_reward) == pytest.approx(-1.0)


def test_same_key_same_result(sim):
    env, _, step = sim
    reset = jax.jit(env.reset)
    a = E.Action.make(E.PICK_PLACE, _px(0.5, 0.0), _px(0.4, 0.3), 3)
    outs = []
    for _ in range(2):
        st = reset(jax.random.PRNGKey(7))
        outs.append(step(st, a))
    for x, y in zip(jax.tree.leaves(outs[0].pstate.data.qpos), jax.tree.leaves(outs[1].pstate.data.qpos)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(outs[0].obs.height), np.asarray(outs[1].obs.height))
    other = reset(jax.random.PRNGKey(8))
    assert not np.array_equal(np.asarray(other.pstate.data.qpos), np.asarray(outs[0].pstate.data.qpos))


def test_random_primitives_stay_finite_in_a_batch():
    """24 random primitives (2 envs x 12 steps) among 16 loose blocks: no NaN, nothing explodes.
    (25 steps until session 24, cut for CI time; ``python -m experiments.fuzz`` runs thousands.)"""
    env = E.Env(BlocksTask(n_blocks=16))
    benv = E.BatchedEnv(env)
    st = benv.reset(jax.random.split(jax.random.PRNGKey(0), 2))
    rng = np.random.default_rng(0)
    for _ in range(12):
        prim = rng.integers(0, 2, 2)
        # Aim at occupied pixels half of the time, so that picks and pushes hit blocks.
        seg = np.asarray(st.obs.segmentation)
        p0 = np.stack([rng.integers(0, ws.HEIGHT, 2), rng.integers(0, ws.WIDTH, 2)], 1)
        for b in range(2):
            occ = np.argwhere(seg[b] >= 0)
            if len(occ) and rng.random() < 0.5:
                p0[b] = occ[rng.integers(len(occ))]
        p1 = np.stack([rng.integers(0, ws.HEIGHT, 2), rng.integers(0, ws.WIDTH, 2)], 1)
        rot = np.where(prim == E.PUSH, rng.integers(0, 12, 2), rng.integers(0, 36, 2))
        st = benv.step(st, E.Action.make(prim, p0, p1, rot))
        d = st.pstate.data
        assert np.isfinite(np.asarray(d.qpos)).all() and np.isfinite(np.asarray(d.qvel)).all()
        assert not np.asarray(st.info["physics_failed"]).any()
        assert np.isfinite(np.asarray(st.obs.height)).all()
    xpos = np.asarray(st.pstate.data.xpos)[:, env.scene.ids.body]
    assert (np.abs(xpos[..., :2]) < 3.0).all() and (xpos[..., 2] > -0.05).all()


def test_out_of_range_actions_are_rejected_or_clipped(sim):
    env, reset_to, step = sim
    with pytest.raises(ValueError, match="outside the 320x160 heightmap"):
        E.check_action(E.Action.make(E.PUSH, (320, 10), (0, 0), 0))
    with pytest.raises(ValueError, match="Action.rot"):
        E.check_action(E.Action.make(E.PUSH, (10, 10), (0, 0), 12))
    with pytest.raises(ValueError, match="primitive"):
        E.check_action(E.Action.make(2, (10, 10), (0, 0), 0))
    E.check_action(E.Action.make(E.PICK_PLACE, (319, 159), (0, 0), 35))
    a, changed = jax.jit(E.clip_action)(E.Action.make(E.PICK_PLACE, (400, -3), (5, 5), 40))
    assert bool(changed)
    assert np.asarray(a.p0).tolist() == [319, 0] and int(a.rot) == 35
    _, unchanged = E.clip_action(E.Action.make(E.PUSH, (5, 5), (999, 999), 3))
    assert not bool(unchanged)  # p1 is ignored by a push


# -- kinematic moves (issue 12 item 4) ----------------------------------------------------------

def test_kinematic_moves_shorten_the_schedule_and_are_checked():
    cfg = primitives.PrimitiveConfig()
    steps = cfg.segment_steps(0.005)
    # k = 1: pick&place 3 k + 55 control steps, push 2 k + 55; servoed: 130 and 100.
    assert steps.sum(axis=1).tolist() == [57, 58]
    servoed = dataclasses.replace(cfg, kinematic_moves=False).segment_steps(0.005)
    assert servoed.sum(axis=1).tolist() == [100, 130]
    assert not dataclasses.replace(cfg, kinematic_moves=False).kinematic_segments().any()
    assert dataclasses.replace(cfg, kinematic_steps=3).segment_steps(0.005)[1].tolist() == [
        3, 20, 15, 3, 20, 3]
    for bad in ({"kinematic_steps": 0}, {"kinematic_steps": 1.5}, {"kinematic_moves": 1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            primitives.PrimitiveConfig(**bad)


def _tip_frame(env, data, obj):
    """Object ``obj``'s position [3] and rotation [3, 3] in the suction tip's frame."""
    ids = env.scene.ids
    r_tip = np.asarray(data.site_xmat[ids.tip_site])
    p_tip = np.asarray(data.site_xpos[ids.tip_site])
    body = ids.body[obj]
    return r_tip.T @ (np.asarray(data.xpos[body]) - p_tip), r_tip.T @ np.asarray(data.xmat[body])


def test_kinematic_move_carries_the_held_object_rigidly_with_the_tip(sim):
    """The arm jumps to a new pose, turned by 100 degrees: the welded block keeps its pose in
    the tip's frame, everything else keeps its own, and the arm and the block are at rest."""
    env, reset_to, _ = sim
    ids = env.scene.ids
    forward = jax.jit(lambda s: physics.forward(env.scene.model, s))
    st = reset_to(_layout(env, {B0: (0.45, 0.1, BLOCK_Z, 0.2), B1: (0.6, -0.2, BLOCK_Z, 0.0)}))
    # The tip just above B0, the block hanging under it, its weld on.
    q_a = kinematics.ik_down(jnp.array([0.45, 0.1, 0.2]), 0.1, st.arm.q_cmd).q
    d = st.pstate.data
    qpos = d.qpos.at[ids.arm_qpos_adr].set(q_a)
    qpos = qpos.at[ids.qpos_adr[B0] + 2].set(0.18)
    pst = forward(st.pstate.replace(data=d.replace(qpos=qpos)))
    pst = forward(suction.activate(ids, pst, jnp.int32(B0), jnp.bool_(True)))
    before = _tip_frame(env, pst.data, B0)
    q_b = kinematics.ik_down(jnp.array([0.55, -0.15, 0.25]), 0.1 + np.radians(100), q_a).q
    moved = forward(primitives.kinematic_move(env.scene, pst, q_b))
    after = _tip_frame(env, moved.data, B0)
    np.testing.assert_allclose(after[0], before[0], atol=1e-5)
    np.testing.assert_allclose(after[1], before[1], atol=1e-5)
    np.testing.assert_allclose(np.asarray(moved.data.qpos[ids.arm_qpos_adr]), np.asarray(q_b), atol=1e-6)
    assert float(jnp.abs(moved.data.qvel[ids.arm_dof_adr]).max()) == 0.0
    assert float(jnp.abs(moved.data.qvel[ids.dof_adr[B0] + np.arange(6)]).max()) == 0.0
    np.testing.assert_allclose(np.asarray(moved.data.site_xpos[ids.tip_site]), [0.55, -0.15, 0.25], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(moved.data.xpos[ids.body[B1]]), np.asarray(pst.data.xpos[ids.body[B1]]))
    # Nothing held: only the arm moves.
    free = forward(primitives.kinematic_move(env.scene, suction.release(pst), q_b))
    np.testing.assert_allclose(np.asarray(free.data.xpos[ids.body[B0]]), np.asarray(pst.data.xpos[ids.body[B0]]), atol=1e-6)


def test_kinematic_and_servoed_moves_give_the_same_outcome(sim):
    """The same pick&place (a 90 degree turn) and push with servoed transits and lifts (the
    schedule of sessions 1-30): the same flags, the block within 5 mm and 5 degrees, in fewer
    physics steps."""
    env, reset_to, step = sim
    servoed_cfg = dataclasses.replace(env.config, primitive=dataclasses.replace(
        env.config.primitive, kinematic_moves=False))
    servoed = jax.jit(E.Env(_TestTask(), servoed_cfg).step)
    st = reset_to(_layout(env, {B0: (0.45, 0.1, BLOCK_Z, 0.3), B1: (0.5, -0.2, BLOCK_Z, 0.0),
                                PAD: (0.6, -0.25, 0.0, 0.0)}))
    pick = E.Action.make(E.PICK_PLACE, _px(0.45, 0.1), _px(0.55, 0.05), 9)
    push = E.Action.make(E.PUSH, _px(0.45, -0.2), (0, 0), 0)
    for action, obj in ((pick, B0), (push, B1)):
        fast, slow = step(st, action), servoed(st, action)
        for key in ("picked", "placed", "held_object", "lowered", "action_succeeded"):
            assert np.asarray(fast.info[key]).item() == np.asarray(slow.info[key]).item(), key
        (pf, yf), (ps, ys) = _pose(env, fast, obj), _pose(env, slow, obj)
        assert np.linalg.norm(pf - ps) < 0.005
        assert np.degrees(_angle_diff(yf, ys)) < 5
        assert int(fast.info["physics_steps"]) < int(slow.info["physics_steps"])
