"""block-stacking: clean and cluttered episodes (``task_episodes_b.py``) and its progress from
constructed poses."""
import jax.numpy as jnp
import numpy as np
import pytest

import task_episodes_b as episodes
from hclm_jax.env import tasks
from hclm_jax.env.tasks import stack_block_pyramid as P
from test_tasks_b import BASE_XY, BASE_YAW

test_clean_oracle_succeeds, test_cluttered_version_occludes_targets, _free_rollouts = (
    episodes.tests_for("block-stacking", cluttered_slow=True))


def test_block_stacking_levels_count_bottom_up():
    task = tasks.make("block-stacking")
    slots = P.slots_world(task.geom, jnp.asarray(BASE_XY, jnp.float32), jnp.float32(BASE_YAW))
    goal = {"slots": slots, "yaw": jnp.float32(BASE_YAW)}
    far = np.array([[0.4, -0.3, 0.02], [0.5, -0.3, 0.02], [0.6, -0.3, 0.02]])

    def p(levels, yaw=(0.3, 1.0, -0.7)):
        xyz = far.copy()
        for i, k in levels:
            xyz[i] = np.asarray(slots[k])
        return float(task.progress_of(jnp.asarray(xyz, jnp.float32), jnp.asarray(yaw, jnp.float32), goal))

    assert p([]) == 0.0
    assert p([(2, 0)]) == pytest.approx(1 / 3)
    assert p([(2, 0), (0, 1)]) == pytest.approx(2 / 3)
    assert p([(2, 0), (0, 1), (1, 2)]) == pytest.approx(1.0)  # any order, any yaw
    assert p([(0, 1)]) == 0.0  # a block at level 1 without level 0
    assert p([(0, 0), (1, 2)]) == pytest.approx(1 / 3)
