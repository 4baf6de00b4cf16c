"""packing-boxes: clean and cluttered episodes (``task_episodes_b.py``), its physics step, and
the zone fractions and box split as pure functions."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import task_episodes_b as episodes
from hclm_jax.env import env as E
from hclm_jax.env import tasks
from hclm_jax.env.tasks import packing_boxes

test_clean_oracle_succeeds, test_cluttered_version_occludes_targets, _free_rollouts = (
    episodes.tests_for("packing-boxes", cluttered_slow=True))


def test_packing_boxes_halves_the_physics_step_and_keeps_the_control_step():
    """Issue 15: packing-boxes runs 2.5 ms physics steps (4 per 10 ms control step); the other
    tasks keep 5 ms (2 per control step); ``task.timestep_divisor=1`` restores 5 ms."""
    import dataclasses

    for name, dt, substeps in (("packing-boxes", 0.0025, 4), ("cluttered-packing-boxes", 0.0025, 4),
                               ("block-stacking", 0.005, 2)):
        scene_config, prim = E.physics_settings(tasks.make(name), E.EnvConfig())
        assert (scene_config.timestep, prim.control_substeps) == pytest.approx((dt, substeps)), name
        assert prim.control_dt(scene_config.timestep) == pytest.approx(0.01)
    off = tasks.make("packing-boxes", dataclasses.replace(packing_boxes.default_config(), timestep_divisor=1))
    scene_config, prim = E.physics_settings(off, E.EnvConfig())
    assert (scene_config.timestep, prim.control_substeps) == pytest.approx((0.005, 2))
    env = episodes.rollout("packing-boxes").env  # the env the oracle test steps
    assert env.scene.mj_model.opt.timestep == pytest.approx(0.0025)
    assert env.primitive_config.control_substeps == 4 and env.config.primitive.control_substeps == 2
    with pytest.raises(ValueError, match="timestep_divisor"):
        dataclasses.replace(packing_boxes.default_config(), timestep_divisor=0)


def test_packing_zone_fraction_of_a_box_half_inside():
    zone_xy, zone_yaw, zone_half = jnp.array([0.5, 0.2]), 0.3, jnp.array([0.1, 0.06])
    c, s = math.cos(zone_yaw), math.sin(zone_yaw)
    box_half = jnp.array([[0.03, 0.02], [0.03, 0.02], [0.03, 0.02]])
    # Box 0 centred on the zone's +x edge, aligned: half its points inside. Box 1 well inside,
    # box 2 well outside.
    local = np.array([[0.1, 0.0], [0.0, 0.0], [0.3, 0.0]])
    world = np.asarray(zone_xy) + local @ np.array([[c, -s], [s, c]]).T
    pos = jnp.asarray(np.concatenate([world, np.full((3, 1), 0.025)], 1), jnp.float32)
    mat = jnp.asarray(np.tile(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), (3, 1, 1)), jnp.float32)
    frac = packing_boxes.zone_fractions(pos, mat, box_half, zone_xy, zone_yaw, zone_half, 8)
    np.testing.assert_allclose(np.asarray(frac), [0.5, 1.0, 0.0], atol=1e-6)
    # Area-weighted total: boxes 0 and 1 active, equal areas -> 0.75; a larger inside box weighs more.
    active = jnp.array([True, True, False])
    assert float(packing_boxes.packed_fraction(frac, box_half, active)) == pytest.approx(0.75)
    big = box_half.at[1].set(jnp.array([0.06, 0.04]))
    assert float(packing_boxes.packed_fraction(frac, big, active)) == pytest.approx(0.9)


def test_packing_split_tiles_the_container():
    cfg = packing_boxes.default_config()
    split = jax.jit(lambda k, h: packing_boxes.split_boxes(k, h, cfg))
    for i, half in enumerate([(0.14, 0.14), (0.04, 0.12), (0.015, 0.015)]):
        lo, hi, n = (np.asarray(a) for a in split(jax.random.PRNGKey(i), jnp.array(half)))
        n = int(n)
        assert 1 <= n <= cfg.max_boxes
        lo, hi = lo[:n], hi[:n]
        assert (lo >= -np.array(half) - 1e-6).all() and (hi <= np.array(half) + 1e-6).all()
        assert (hi - lo > cfg.min_box - cfg.split_margin / 2 - 1e-6).all() or n == 1
        for a in range(n):  # disjoint, with the split margin between neighbours
            for b in range(a + 1, n):
                gap = np.maximum(lo[a] - hi[b], lo[b] - hi[a]).max()
                assert gap >= cfg.split_margin - 1e-6
        area = np.prod(hi - lo, axis=1).sum()
        assert area > 0.5 * 4 * half[0] * half[1]
    # A large container fills the pool; a tiny one gives a single box.
    assert int(split(jax.random.PRNGKey(0), jnp.array([0.14, 0.14]))[2]) == cfg.max_boxes
    assert int(split(jax.random.PRNGKey(0), jnp.array([0.015, 0.015]))[2]) == 1
