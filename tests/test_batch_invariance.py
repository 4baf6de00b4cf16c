"""A world's episode does not depend on the other worlds of its batch (issue 15, item 2)."""
import jax
import numpy as np

from experiments import fuzz
from hclm_jax.env import env as E
from hclm_jax.env import tasks

TASK = "block-insertion"
STEPS = 2


HEIGHT_ATOL = 1e-5  # m; measured on a 2-core CPU: 5.2e-8 at most (369 of 51 200 pixels differ)
QPOS_ATOL = 1e-4


def test_world_alone_equals_world_among_others():
    """World 0 stepped alone (batch 1) and among 3 others (batch 4) with the same reset key and
    the same random primitives: rewards and done flags are equal, heightmaps and qpos equal to
    float rounding. Not bitwise: XLA:CPU vectorises the batch-4 program differently and
    reorders float sums (docs/design-notes.md "Determinism in batches")."""
    benv = E.BatchedEnv(E.Env(tasks.make(TASK)))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    st1, st4 = benv.reset(keys[:1]), benv.reset(keys)
    for k in jax.random.split(jax.random.PRNGKey(4), STEPS):
        a4 = fuzz.random_actions(k, 4, out_of_range_share=0.0)
        a1 = jax.tree.map(lambda x: x[:1], a4)
        st1 = benv.step(st1, a1, check=False)
        st4 = benv.step(st4, a4, check=False)
        h1, h4 = np.asarray(st1.obs.height[0]), np.asarray(st4.obs.height[0])
        q1, q4 = np.asarray(st1.pstate.data.qpos[0]), np.asarray(st4.pstate.data.qpos[0])
        print(f"max |dh| {np.abs(h1 - h4).max():.3g} m, max |dqpos| {np.abs(q1 - q4).max():.3g}")
        np.testing.assert_allclose(h1, h4, rtol=0, atol=HEIGHT_ATOL)
        np.testing.assert_allclose(q1, q4, rtol=0, atol=QPOS_ATOL)
        assert float(st1.reward[0]) == float(st4.reward[0])
        assert bool(st1.done[0]) == bool(st4.done[0])
