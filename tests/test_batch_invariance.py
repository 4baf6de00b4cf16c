"""A world's episode does not depend on the other worlds of its batch (issue 15, item 2)."""
import jax
import numpy as np

from experiments import fuzz
from hclm_jax.env import env as E
from hclm_jax.env import tasks

TASK = "block-insertion"
STEPS = 2


def test_world_alone_equals_world_among_others():
    """World 0 stepped alone (batch 1) and among 3 others (batch 4) with the same reset key and
    the same random primitives: heightmaps, qpos, rewards and done flags are bitwise equal on
    CPU."""
    benv = E.BatchedEnv(E.Env(tasks.make(TASK)))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    st1, st4 = benv.reset(keys[:1]), benv.reset(keys)
    for k in jax.random.split(jax.random.PRNGKey(4), STEPS):
        a4 = fuzz.random_actions(k, 4, out_of_range_share=0.0)
        a1 = jax.tree.map(lambda x: x[:1], a4)
        st1 = benv.step(st1, a1, check=False)
        st4 = benv.step(st4, a4, check=False)
        np.testing.assert_array_equal(np.asarray(st1.obs.height[0]), np.asarray(st4.obs.height[0]))
        np.testing.assert_array_equal(np.asarray(st1.pstate.data.qpos[0]),
                                      np.asarray(st4.pstate.data.qpos[0]))
        assert float(st1.reward[0]) == float(st4.reward[0])
        assert bool(st1.done[0]) == bool(st4.done[0])
