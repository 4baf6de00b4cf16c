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

from hclm_jax import workspace as ws
from hclm_jax.env import layout as L
from hclm_jax.env.task import OracleAction, Task
from hclm_jax.env.tasks import clutter as C

NAME = "block-insertion"
RED_RGBA = (255 / 255, 87 / 255, 89 / 255, 1.0)  # Ravens' red
FIXTURE_RGBA = (0.5, 0.5, 0.5, 1.0)
BLOCK_RADIUS = 0.068  # footprint radius of the L block about its origin (m)
FIXTURE_RADIUS = 0.075  # same for the fixture's outer walls (m)


@dataclasses.dataclass(frozen=True)
class BlockInsertionConfig:
    """Settings of block-insertion.

    Attributes:
      pos_eps: xy tolerance (m) of the match (Ravens: 0.01).
      rot_eps_deg: yaw tolerance (degrees) of the match (Ravens: 15).
      max_steps: episode length of the clean task (Ravens: 3).
      cluttered_max_steps: episode length of the cluttered task (ours, DESIGN section 6: 8).
      edge_margin: clearance (m) between an object's footprint and the workspace edge or the
        y = 0 line between the halves (ours: keeps everything reachable and fully in view).
      yaw_bins: the fixture's yaw minus the block's is a multiple of 2 pi / yaw_bins (ours: the
        36 place bins); 0 draws both yaws independently.
      min_visible_pixels: the oracle needs at least this many visible pixels of the block (ours).
      clutter: grey cubes of the cluttered version.
    """

    pos_eps: float = 0.01
    rot_eps_deg: float = 15.0
    max_steps: int = 3
    cluttered_max_steps: int = 8
    edge_margin: float = 0.02
    yaw_bins: int = ws.PLACE_ROTATIONS
    min_visible_pixels: int = 16
    clutter: C.ClutterConfig = C.ClutterConfig()

    def __post_init__(self):
        if self.pos_eps <= 0 or self.rot_eps_deg <= 0:
            raise ValueError("BlockInsertionConfig.pos_eps and rot_eps_deg must be > 0")
        if self.max_steps < 1 or self.cluttered_max_steps < 1:
            raise ValueError("BlockInsertionConfig max steps must be >= 1")
        if not 0 <= self.edge_margin <= 0.1:
            raise ValueError(f"BlockInsertionConfig.edge_margin must be in [0, 0.1] m, got {self.edge_margin}")
        if self.yaw_bins < 0:
            raise ValueError(f"BlockInsertionConfig.yaw_bins must be >= 0, got {self.yaw_bins}")


def default_config() -> BlockInsertionConfig:
    return BlockInsertionConfig()


class BlockInsertion(Task):
    """The block-insertion task; ``cluttered`` adds the grey cubes. Goal: {"xy": [2], "yaw": []}."""

    def __init__(self, config: BlockInsertionConfig, cluttered: bool):
        self.config, self.cluttered = config, bool(cluttered)
        base = (("l_block", 1), ("l_fixture", 1))
        self.name = ("cluttered-" if cluttered else "") + NAME
        self.pool = base + (C.clutter_pool(config.clutter) if cluttered else ())
        self.block, self.fixture = 0, 1
        self.targets = np.array([self.block], np.int32)
        self.clutter = C.clutter_objects(base, config.clutter) if cluttered else np.zeros(0, np.int32)
        self.max_steps = config.cluttered_max_steps if cluttered else config.max_steps
        self.reset_settle_steps = config.clutter.settle_steps if cluttered else 0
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
