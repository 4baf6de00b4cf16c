"""place-red-in-green (Ravens) and cluttered-place-red-in-green (DESIGN section 6).

1-3 green bowls (template ``bowl``, static) in the left half (y > 0) and 1..n_bowls red 4 cm
blocks (``block``, free) in the right half (y < 0), as in Ravens (``n_bowls`` uniform in 1..3,
``n_red`` uniform in 1..n_bowls), plus distractors: bowls (left half) and blocks (right half)
of other colours (Ravens' palette without red, green and the clutter grey). The pool is fixed;
each episode draws its counts and parks the unused objects. Goal: every red block in a distinct
green bowl, i.e. its centre within ``pos_eps`` (Ravens: 5 cm) of a bowl centre in xy, rotation
ignored; each bowl takes one block (Ravens: no replacement). Progress = matched red blocks /
n_red (Ravens gives each block its share).

Pool order (object indices): green bowls, distractor bowls, red blocks, distractor blocks, then
the clutter cubes of the cluttered version.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import config_checks as check
from hclm_jax.env import layout as L
from hclm_jax.env.task import OracleAction, Task
from hclm_jax.env.tasks import clutter as C
from hclm_jax.env.tasks.base import TaskConfig

NAME = "place-red-in-green"
# Ravens' colour palette (utils.COLORS), as 0..255 RGB.
RED = (255, 87, 89)
GREEN = (89, 169, 79)
DISTRACTOR_COLORS = (
    (78, 121, 167),  # blue
    (242, 142, 43),  # orange
    (237, 201, 72),  # yellow
    (176, 122, 161),  # purple
    (255, 157, 167),  # pink
    (118, 183, 178),  # cyan
    (156, 117, 95),  # brown
)
BOWL_RADIUS = 0.0575 * 2**0.5 + 0.002  # footprint radius of a bowl at any yaw (m)
BLOCK_RADIUS = 0.03  # of a 4 cm block at any yaw, rounded up (m)


def _rgba(rgb):
    return tuple(c / 255.0 for c in rgb) + (1.0,)


@dataclasses.dataclass(frozen=True)
class PlaceRedInGreenConfig(TaskConfig):
    """Settings of place-red-in-green (``TaskConfig`` documents the common fields).

    Attributes:
      max_steps: 10 (Ravens).
      cluttered_max_steps: 12 (ours, DESIGN section 6).
      max_bowls: largest number of green bowls (Ravens: 3; in [1, 4]); also the largest number
        of red blocks.
      distractor_bowls: largest number of distractor bowls per episode (ours: 2, in [0, 3];
        drawn 0..max).
      distractor_blocks: largest number of distractor blocks per episode (ours: 3, in [0, 6];
        drawn 0..max). Ravens adds up to 6 distractors of either kind wherever they fit; ours
        keeps bowls left and blocks right like every other static and target object.
      pos_eps: xy tolerance (m) between a red block and a bowl centre (Ravens: 0.05; > 0).
      block_clearance: extra clearance (m) between blocks at reset (ours: keeps picks clean).
      min_visible_pixels: the oracle picks only blocks with at least this many visible pixels.
    """

    max_steps: int = 10
    cluttered_max_steps: int = 12
    max_bowls: int = 3
    distractor_bowls: int = 2
    distractor_blocks: int = 3
    pos_eps: float = 0.05
    block_clearance: float = 0.01
    min_visible_pixels: int = 16

    def __post_init__(self):
        super().__post_init__()
        check.in_range(self, "max_bowls", 1, 4)
        check.in_range(self, "distractor_bowls", 0, 3)
        check.in_range(self, "distractor_blocks", 0, 6)
        check.above(self, "pos_eps", 0, unit="m")


def default_config() -> PlaceRedInGreenConfig:
    return PlaceRedInGreenConfig()


class PlaceRedInGreen(Task):
    """Goal: {"bowl_xy": [nb, 2], "bowl_active": [nb] bool, "red_active": [nb] bool}."""

    def __init__(self, config: PlaceRedInGreenConfig, cluttered: bool):
        self.config, self.cluttered = config, bool(cluttered)
        nb, ndb, ndk = config.max_bowls, config.distractor_bowls, config.distractor_blocks
        base = (("bowl", nb + ndb), ("block", nb + ndk))
        (self.name, self.pool, self.clutter, self.max_steps,
         self.reset_settle_steps) = config.version(NAME, base, cluttered)
        bowls, blocks = C.pool_ranges(base)
        self.green, self.dist_bowls = bowls[:nb], bowls[nb:]
        self.red, self.dist_blocks = blocks[:nb], blocks[nb:]
        self.targets = self.red
        self.max_half_extent = None

    def init(self, key, scene, fields):
        cfg = self.config
        nb, ndb, ndk = cfg.max_bowls, cfg.distractor_bowls, cfg.distractor_blocks
        keys = jax.random.split(key, 9)
        n_bowls = jax.random.randint(keys[0], (), 1, nb + 1)
        n_red = jax.random.randint(keys[1], (), 1, n_bowls + 1)
        n_db = jax.random.randint(keys[2], (), 0, ndb + 1)
        n_dk = jax.random.randint(keys[3], (), 0, ndk + 1)

        # Bowls (green first, so they are the likeliest to fit), left half.
        bowls = np.concatenate([self.green, self.dist_bowls])
        lo, hi = C.half_box(BOWL_RADIUS + cfg.edge_margin, static=True)
        bxy, bok = L.sample_positions(keys[4], jnp.full(len(bowls), BOWL_RADIUS), lo, hi)
        want_b = jnp.concatenate([jnp.arange(nb) < n_bowls, jnp.arange(ndb) < n_db])
        bok = bok & want_b
        byaw = jax.random.uniform(keys[5], (len(bowls),), minval=-jnp.pi, maxval=jnp.pi)
        n_green = jnp.sum(bok[:nb])
        # Blocks (red first), right half.
        blocks = np.concatenate([self.red, self.dist_blocks])
        r = BLOCK_RADIUS + 0.5 * cfg.block_clearance
        lo, hi = C.half_box(BLOCK_RADIUS + cfg.edge_margin, static=False)
        kxy, kok = L.sample_positions(keys[6], jnp.full(len(blocks), r), lo, hi)
        want_k = jnp.concatenate([jnp.arange(nb) < jnp.minimum(n_red, n_green), jnp.arange(ndk) < n_dk])
        kok = kok & want_k
        kyaw = jax.random.uniform(keys[7], (len(blocks),), minval=-jnp.pi, maxval=jnp.pi)

        lay = L.parked_layout(scene)
        lay = C.place_objects(lay, bowls, bxy, jnp.zeros(len(bowls)), byaw, bok)
        lay = C.place_objects(lay, blocks, kxy, C.rest_z(scene, blocks), kyaw, kok)

        k_col, k_clutter = jax.random.split(keys[8])
        palette = jnp.asarray([_rgba(c) for c in DISTRACTOR_COLORS], jnp.float32)
        distract = np.concatenate([self.dist_bowls, self.dist_blocks])
        pick = jax.random.randint(k_col, (len(distract),), 0, len(DISTRACTOR_COLORS))
        fields = C.set_rgba(scene, fields, self.green, _rgba(GREEN))
        fields = C.set_rgba(scene, fields, self.red, _rgba(RED))
        fields = C.set_rgba(scene, fields, distract, palette[pick])
        if self.cluttered:
            lay = C.drop_clutter(k_clutter, scene, lay, self.targets, self.clutter, cfg.clutter)
            fields = C.grey_fields(scene, fields, self.clutter)
        goal = {"bowl_xy": bxy[:nb], "bowl_active": bok[:nb], "red_active": kok[:nb]}
        return lay, fields, goal

    # -- goal checks ---------------------------------------------------------------------------
    def _matches(self, scene, pstate, goal):
        """(matched [nb] bool per red block, occupied [nb] bool per bowl, red xy [nb, 2])."""
        xy, _, _ = C.object_xy_yaw(scene, pstate, self.red)
        d = jnp.linalg.norm(xy[:, None, :] - goal["bowl_xy"][None, :, :], axis=-1)  # [red, bowl]
        inside = (d < self.config.pos_eps) & goal["bowl_active"][None, :] & goal["red_active"][:, None]
        # Bowls are >= 2 x pos_eps apart, so a block is inside at most one bowl; a bowl counts
        # once (the lowest-index red block in it is the matched one).
        first = jnp.cumsum(inside, axis=0) == 1
        matched_pair = inside & first
        return jnp.any(matched_pair, axis=1), jnp.any(inside, axis=0), xy

    def progress(self, scene, pstate, fields, goal):
        matched, _, _ = self._matches(scene, pstate, goal)
        n_red = jnp.maximum(jnp.sum(goal["red_active"]), 1)
        return jnp.sum(matched).astype(jnp.float32) / n_red

    def failed(self, scene, pstate, goal):
        xy, _, _ = C.object_xy_yaw(scene, pstate, self.red)
        return jnp.any(goal["red_active"] & ~C.in_workspace(xy))

    def oracle(self, key, scene, pstate, fields, obs, goal):
        del key, fields
        matched, occupied, xy = self._matches(scene, pstate, goal)
        free = goal["bowl_active"] & ~occupied
        d = jnp.linalg.norm(xy[:, None, :] - goal["bowl_xy"][None, :, :], axis=-1)
        d = jnp.where(free[None, :], d, jnp.inf)
        nearest = jnp.argmin(d, axis=1)
        dist = jnp.min(d, axis=1)
        pix, n_vis, clear = C.pick_pixels(obs.segmentation, obs.height, self.red)
        visible = n_vis >= self.config.min_visible_pixels
        cand = C.prefer_clear(goal["red_active"] & ~matched & visible & jnp.isfinite(dist), clear)
        i = jnp.argmax(jnp.where(cand, dist, -1.0))
        p0 = pix[i]
        _, yaw, _ = C.object_xy_yaw(scene, pstate, self.red)
        p1, rot, inside = C.place_action(p0, xy[i], yaw[i], goal["bowl_xy"][nearest[i]], yaw[i])
        return OracleAction(p0=p0, p1=p1, rot=rot, valid=jnp.any(cand) & inside)


def make_task(config: PlaceRedInGreenConfig, cluttered: bool) -> Task:
    return PlaceRedInGreen(config, cluttered)
