"""stack-block-pyramid (clean and cluttered episodes; progress and STP reward from constructed
poses) and the configs of the three tasks of this half; block-stacking and packing-boxes have
files of their own (``test_tasks_b_stacking.py``, ``test_tasks_b_packing.py``), the shared
episode checks are in ``task_episodes_b.py``. Progress tests use constructed poses through the
tasks' pure functions (no physics).
"""
import math

import jax.numpy as jnp
import numpy as np
import pytest

import task_episodes_b as episodes
from hclm_jax.env import tasks
from hclm_jax.env.reward import stp_reward
from hclm_jax.env.tasks import block_stacking, packing_boxes, stack_block_pyramid as P
from task_episodes_b import CLEAN

test_clean_oracle_succeeds, test_cluttered_version_occludes_targets, _free_rollouts = (
    episodes.tests_for("stack-block-pyramid"))


# -- progress from constructed states --------------------------------------------------------

BASE_XY, BASE_YAW = np.array([0.5, 0.25]), 0.4


def _pyramid():
    task = tasks.make("stack-block-pyramid")
    goal = {"slots": P.slots_world(task.geom, jnp.asarray(BASE_XY, jnp.float32), jnp.float32(BASE_YAW)),
            "yaw": jnp.float32(BASE_YAW)}
    return task, goal


def _poses(goal, on_slots, yaw_offset=0.0):
    """Block centres [6, 3] and yaws: block i on slot j for (i, j) in on_slots, the rest on the
    table in the right half."""
    xyz = np.stack([np.array([0.3 + 0.06 * i, -0.3, 0.02]) for i in range(6)])
    yaw = np.zeros(6)
    slots = np.asarray(goal["slots"])
    for i, j in on_slots:
        xyz[i] = slots[j]
        yaw[i] = BASE_YAW + yaw_offset + (math.pi / 2) * i  # any multiple of 90 deg matches
    return jnp.asarray(xyz, jnp.float32), jnp.asarray(yaw, jnp.float32)


def test_pyramid_bottom_row_gives_one_half():
    task, goal = _pyramid()
    p = lambda on, **kw: float(task.progress_of(*_poses(goal, on, **kw), goal))
    assert p([]) == 0.0
    assert p([(0, 1)]) == pytest.approx(1 / 6)
    assert p([(0, 2), (1, 0), (2, 1)]) == pytest.approx(1 / 2)  # any block of the row in any slot
    assert p([(0, 2), (1, 0), (2, 1), (3, 3)]) == pytest.approx(1 / 2 + 1 / 6)
    assert p([(0, 0), (1, 1), (2, 2), (3, 4), (4, 3)]) == pytest.approx(5 / 6)
    assert p([(0, 0), (1, 1), (2, 2), (3, 3), (4, 4), (5, 5)]) == pytest.approx(1.0)
    # Ravens fixes the rows by colour: the red (top) block on a pad counts for nothing.
    assert p([(5, 0)]) == 0.0
    # 15 degrees of rotation tolerance modulo 90 degrees.
    assert p([(0, 0), (1, 1), (2, 2)], yaw_offset=math.radians(10)) == pytest.approx(1 / 2)
    assert p([(0, 0), (1, 1), (2, 2)], yaw_offset=math.radians(40)) == 0.0


def test_pyramid_middle_block_before_bottom_row_gets_nothing():
    task, goal = _pyramid()
    p = lambda on: float(task.progress_of(*_poses(goal, on), goal))
    two = [(0, 0), (1, 1)]
    assert p(two + [(3, 3)]) == pytest.approx(p(two)) == pytest.approx(1 / 3)
    assert p(two + [(3, 3), (4, 4), (5, 5)]) == pytest.approx(1 / 3)


def test_pyramid_toppled_row_gives_negative_stp_reward():
    task, goal = _pyramid()
    before = task.progress_of(*_poses(goal, [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4)]), goal)
    # Block 1 (bottom middle) knocked off: the middle row no longer counts.
    xyz, yaw = _poses(goal, [(0, 0), (2, 2)])
    xyz = xyz.at[3].set(goal["slots"][3] - jnp.array([0.0, 0.0, 0.04]))  # fell onto the base
    xyz = xyz.at[4].set(goal["slots"][4])
    after = task.progress_of(xyz, yaw, goal)
    assert float(before) == pytest.approx(5 / 6) and float(after) == pytest.approx(1 / 3)
    for is_push in (False, True):
        r = stp_reward(before, after, jnp.bool_(is_push), jnp.bool_(False))
        assert float(r) == pytest.approx(1 / 3 - 5 / 6)
    # And completing a row is a positive step (pick&place success).
    r = stp_reward(jnp.float32(1 / 3), jnp.float32(1 / 2), jnp.bool_(False), jnp.bool_(True))
    assert float(r) == pytest.approx(1.0)


def test_configs_are_fresh_typed_and_checked():
    for name in CLEAN:
        a, b = tasks.default_config(name), tasks.default_config(name)
        assert a == b and a is not b
        assert tasks.make(name).max_steps == {"stack-block-pyramid": 12, "block-stacking": 12,
                                              "packing-boxes": 20}[name]
        assert tasks.make("cluttered-" + name).max_steps == {"stack-block-pyramid": 20,
                                                             "block-stacking": 20,
                                                             "packing-boxes": 30}[name]
    with pytest.raises(ValueError, match="zone_min"):
        packing_boxes.PackingBoxesConfig(zone_min=0.5)
    with pytest.raises(ValueError, match="pos_eps"):
        block_stacking.BlockStackingConfig(pos_eps=0.0)
    with pytest.raises(TypeError, match="StackBlockPyramidConfig"):
        tasks.make("stack-block-pyramid", block_stacking.default_config())
