"""block-insertion (Ravens) and cluttered-block-insertion (DESIGN section 6).

A red L block (template ``l_block``, free) lies in the right half of the workspace (y < 0), a
grey L fixture (``l_fixture``, static, 4 mm clearance per side) in the left half (y > 0), both
at random collision-free positions and yaws. Goal: the block's pose equals the fixture's (same
body-frame convention in both templates): xy within ``pos_eps`` and yaw within ``rot_eps`` with
no symmetry. Progress is 1 on the match, else 0 (one goal step). Single-step task: the oracle
inserts the block in one pick&place.

Our choice: the fixture's yaw differs from the block's by a multiple of the 10-degree place
rotation bin, so that a pick&place of the 36-bin action space can insert the block exactly (the
fixture's 4 mm clearance is smaller than the 7 mm an 8 cm arm swings over 5 degrees).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import config_checks as check
from hclm_jax import workspace as ws
from hclm_jax.env import layout as L
from hclm_jax.env.task import OracleAction, Task
from hclm_jax.env.tasks import clutter as C
from hclm_jax.env.tasks.base import TaskConfig

NAME = "block-insertion"
RED_RGBA = (255 / 255, 87 / 255, 89 / 255, 1.0)  # Ravens' red
FIXTURE_RGBA = (0.5, 0.5, 0.5, 1.0)
BLOCK_RADIUS = 0.068  # footprint radius of the L block about its origin (m)
FIXTURE_RADIUS = 0.075  # same for the fixture's outer walls (m)


@dataclasses.dataclass(frozen=True)
class BlockInsertionConfig(TaskConfig):
    """Settings of block-insertion (``TaskConfig`` documents the common fields).

    Attributes:
      max_steps: 3 (Ravens).
      cluttered_max_steps: 8 (ours, DESIGN section 6).
      edge_margin: 0.02 m, in [0, 0.1].
      pos_eps: xy tolerance (m) of the match (Ravens: 0.01; > 0).
      rot_eps_deg: yaw tolerance (degrees) of the match (Ravens: 15; > 0).
      yaw_bins: the fixture's yaw minus the block's is a multiple of 2 pi / yaw_bins (ours: the
        36 place bins); 0 draws both yaws independently (>= 0).
      min_visible_pixels: the oracle needs at least this many visible pixels of the block (ours).
    """

    max_steps: int = 3
    cluttered_max_steps: int = 8
    pos_eps: float = 0.01
    rot_eps_deg: float = 15.0
    yaw_bins: int = ws.PLACE_ROTATIONS
    min_visible_pixels: int = 16

    def __post_init__(self):
        super().__post_init__()
        check.above(self, "pos_eps", 0, unit="m")
        check.above(self, "rot_eps_deg", 0)
        check.in_range(self, "edge_margin", 0, 0.1, unit="m")
        check.at_least(self, "yaw_bins", 0)


def default_config() -> BlockInsertionConfig:
    return BlockInsertionConfig()


class BlockInsertion(Task):
    """The block-insertion task; ``cluttered`` adds the grey cubes. Goal: {"xy": [2], "yaw": []}."""

    def __init__(self, config: BlockInsertionConfig, cluttered: bool):
        self.config, self.cluttered = config, bool(cluttered)
        base = (("l_block", 1), ("l_fixture", 1))
        (self.name, self.pool, self.clutter, self.max_steps,
         self.reset_settle_steps) = config.version(NAME, base, cluttered)
        self.block, self.fixture = 0, 1
        self.targets = np.array([self.block], np.int32)
        self.max_half_extent = None

    def init(self, key, scene, fields):
        cfg = self.config
        k_b, k_f, k_yaw, k_rel, k_c = jax.random.split(key, 5)
        lo, hi = C.half_box(BLOCK_RADIUS + cfg.edge_margin, static=False)
        xy_b, ok_b = L.sample_positions(k_b, jnp.array([BLOCK_RADIUS]), lo, hi)
        lo, hi = C.half_box(FIXTURE_RADIUS + cfg.edge_margin, static=True)
        xy_f, ok_f = L.sample_positions(k_f, jnp.array([FIXTURE_RADIUS]), lo, hi)
        yaw_b = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        if cfg.yaw_bins:
            rel = jax.random.randint(k_rel, (), 0, cfg.yaw_bins) * (2 * jnp.pi / cfg.yaw_bins)
        else:
            rel = jax.random.uniform(k_rel, (), minval=-jnp.pi, maxval=jnp.pi)
        yaw_f = ws.wrap_angle(yaw_b + rel)
        lay = L.parked_layout(scene)
        lay = C.place_objects(lay, [self.block], xy_b, C.rest_z(scene, [self.block]), yaw_b[None], ok_b)
        lay = C.place_objects(lay, [self.fixture], xy_f, jnp.zeros(1), yaw_f[None], ok_f)
        fields = C.set_rgba(scene, fields, [self.block], RED_RGBA)
        fields = C.set_rgba(scene, fields, [self.fixture], FIXTURE_RGBA)
        if self.cluttered:
            lay = C.drop_clutter(k_c, scene, lay, self.targets, self.clutter, cfg.clutter)
            fields = C.grey_fields(scene, fields, self.clutter)
        goal = {"xy": xy_f[0], "yaw": yaw_f}
        return lay, fields, goal

    def match(self, scene, pstate, goal):
        xy, yaw, _ = C.object_xy_yaw(scene, pstate, [self.block])
        close = jnp.linalg.norm(xy[0] - goal["xy"]) < self.config.pos_eps
        aligned = C.angle_diff(yaw[0], goal["yaw"]) < math.radians(self.config.rot_eps_deg)
        return close & aligned

    def progress(self, scene, pstate, fields, goal):
        return self.match(scene, pstate, goal).astype(jnp.float32)

    def failed(self, scene, pstate, goal):
        xy, _, _ = C.object_xy_yaw(scene, pstate, self.targets)
        return ~jnp.all(C.in_workspace(xy))

    def oracle(self, key, scene, pstate, fields, obs, goal):
        del key, fields
        xy, yaw, _ = C.object_xy_yaw(scene, pstate, [self.block])
        p0, n_vis = C.pick_pixel(obs.segmentation, self.block)
        p1, rot, inside = C.place_action(p0, xy[0], yaw[0], goal["xy"], goal["yaw"])
        valid = (n_vis >= self.config.min_visible_pixels) & inside & ~self.match(scene, pstate, goal)
        return OracleAction(p0=p0, p1=p1, rot=rot, valid=valid)


def make_task(config: BlockInsertionConfig, cluttered: bool) -> Task:
    return BlockInsertion(config, cluttered)
