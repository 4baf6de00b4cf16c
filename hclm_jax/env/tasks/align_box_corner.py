"""align-box-corner (Ravens) and cluttered-align-box-corner (DESIGN section 6).

A brown box (template ``box``, free) with sides U(5, 15) x U(5, 15) x U(1, 6) cm (Ravens), its
size a per-env model field, lies in the right half (y < 0); a green corner marker (``corner``,
static, visual only, arms 6 cm along its +x and +y from the corner at its origin) lies in the
left half (y > 0). Goal: a corner of the box on the marker's corner with the box's sides along
the marker's arms, the box in the quadrant between the arms. With sides (sx, sy) and the marker
at corner c, yaw phi, that is one of 4 box poses (as Ravens' 4 goal poses):
centre c + R(phi) (sx/2, sy/2) with yaw phi or phi + pi, and centre c + R(phi) (sy/2, sx/2)
with yaw phi + pi/2 or phi + 3 pi/2. Match: xy within ``pos_eps`` and yaw within ``rot_eps`` of
any of them; progress 1 on a match (one goal step).

Ravens places its corner marker at the box centre's target with the box's size; ours keeps
the marker's arms fixed (the template) and puts the marker's pose at the corner itself.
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
from hclm_jax.env import scene as scene_lib
from hclm_jax.env.task import OracleAction, Task
from hclm_jax.env.tasks import clutter as C
from hclm_jax.env.tasks.base import TaskConfig

NAME = "align-box-corner"
BROWN_RGBA = (156 / 255, 117 / 255, 95 / 255, 1.0)  # Ravens' brown
GREEN_RGBA = (89 / 255, 169 / 255, 79 / 255, 1.0)  # Ravens' green
MARKER_ARM = 0.06  # length (m) of the marker's arms (mjcf/objects/corner.xml)


@dataclasses.dataclass(frozen=True)
class AlignBoxCornerConfig(TaskConfig):
    """Settings of align-box-corner (``TaskConfig`` documents the common fields).

    Attributes:
      max_steps: 3 (Ravens).
      cluttered_max_steps: 8 (ours, DESIGN section 6).
      edge_margin: 0.02 m, between the footprints (the box; the marker's target quadrant) and
        the workspace edges / the y = 0 line.
      size_low, size_high: box side ranges (m), x, y, z (Ravens: 5-15, 5-15, 1-6 cm); three
        positive sides each, low <= high, high at most 20 cm (x, y) and 10 cm (z).
      density: box density (kg/m^3, > 0); ours: the template's 0.1 kg per 10 x 10 x 3.5 cm.
      pos_eps: xy tolerance (m) of the match (Ravens: 0.01; > 0).
      rot_eps_deg: yaw tolerance (degrees) of the match (Ravens: 15; > 0).
      min_visible_pixels: the oracle needs at least this many visible pixels of the box (ours).
    """

    max_steps: int = 3
    cluttered_max_steps: int = 8
    size_low: tuple[float, float, float] = (0.05, 0.05, 0.01)
    size_high: tuple[float, float, float] = (0.15, 0.15, 0.06)
    density: float = 0.1 / (0.1 * 0.1 * 0.035)
    pos_eps: float = 0.01
    rot_eps_deg: float = 15.0
    min_visible_pixels: int = 16

    def __post_init__(self):
        super().__post_init__()
        lo, hi = np.asarray(self.size_low, float), np.asarray(self.size_high, float)
        sides = (self.size_low, self.size_high)
        check.require(self, "size_low/size_high",
                      lo.shape == (3,) and hi.shape == (3,) and np.all(lo > 0) and np.all(hi >= lo),
                      "3 positive sides (m) each, with low <= high", sides)
        check.require(self, "size_high", hi[:2].max() <= 0.2 and hi[2] <= 0.1,
                      "at most 0.2 m (x, y) and 0.1 m (z)")
        check.above(self, "pos_eps", 0, unit="m")
        check.above(self, "rot_eps_deg", 0)
        check.above(self, "density", 0, unit="kg/m^3")


def default_config() -> AlignBoxCornerConfig:
    return AlignBoxCornerConfig()


def target_poses(corner_xy, corner_yaw, size_xy):
    """The 4 goal poses of the box: (xy [4, 2], yaw [4]) for a marker at ``corner_xy`` [2] with
    yaw ``corner_yaw`` and box sides ``size_xy`` [2] (m)."""
    sx, sy = size_xy[0], size_xy[1]
    r = C.rot2(corner_yaw)
    a = corner_xy + r @ jnp.stack([sx, sy]) / 2
    b = corner_xy + r @ jnp.stack([sy, sx]) / 2
    xy = jnp.stack([a, a, b, b])
    yaw = corner_yaw + jnp.array([0.0, math.pi, 0.5 * math.pi, 1.5 * math.pi])
    return xy, ws.wrap_angle(yaw)


class AlignBoxCorner(Task):
    """Goal: {"xy": [4, 2], "yaw": [4], "size": [3]} (the 4 target poses and the box's sides)."""

    def __init__(self, config: AlignBoxCornerConfig, cluttered: bool):
        self.config, self.cluttered = config, bool(cluttered)
        base = (("box", 1), ("corner", 1))
        (self.name, self.pool, self.clutter, self.max_steps,
         self.reset_settle_steps) = config.version(NAME, base, cluttered)
        self.box, self.marker = 0, 1
        self.targets = np.array([self.box], np.int32)
        self.max_half_extent = {"box": tuple(0.5 * h for h in config.size_high)}

    def resize(self, scene, fields, size):
        """``fields`` with the box's geom of sides ``size`` [3] (m): size, rbound, aabb, mass, inertia."""
        g = int(scene.ids.object_geoms[self.box][0])
        mass = self.config.density * jnp.prod(size)
        return scene_lib.resize_boxes(fields, [g], (0.5 * size)[None], masses=mass[None],
                                      geom_bodyid=scene.mj_model.geom_bodyid)

    def init(self, key, scene, fields):
        cfg = self.config
        k_size, k_box, k_yaw, k_myaw, k_mxy, k_c = jax.random.split(key, 6)
        size = jax.random.uniform(k_size, (3,), minval=jnp.asarray(cfg.size_low), maxval=jnp.asarray(cfg.size_high))
        fields = self.resize(scene, fields, size)
        # Box: right half, clearance = half its diagonal.
        r_box = 0.5 * jnp.linalg.norm(size[:2])
        m = r_box + cfg.edge_margin
        lo = jnp.stack([ws.X_BOUNDS[0] + m, ws.Y_BOUNDS[0] + m])
        hi = jnp.stack([ws.X_BOUNDS[1] - m, -m])
        xy_b = jax.random.uniform(k_box, (2,), minval=lo, maxval=hi)
        yaw_b = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        # Marker: left half, yaw first, then its corner uniformly where the target quadrant
        # (a square of the box's longer side, at least the arm length) fits the half.
        yaw_m = jax.random.uniform(k_myaw, (), minval=-jnp.pi, maxval=jnp.pi)
        side = jnp.maximum(jnp.max(size[:2]), MARKER_ARM)
        sq = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]) * side
        off = sq @ C.rot2(yaw_m).T  # [4, 2] rotated corners
        e = cfg.edge_margin
        lo = jnp.array([ws.X_BOUNDS[0] + e, e]) - jnp.min(off, axis=0)
        hi = jnp.array([ws.X_BOUNDS[1] - e, ws.Y_BOUNDS[1] - e]) - jnp.max(off, axis=0)
        xy_m = jax.random.uniform(k_mxy, (2,), minval=lo, maxval=jnp.maximum(hi, lo))
        lay = L.parked_layout(scene)
        ok = jnp.ones(1, bool)
        lay = C.place_objects(lay, [self.box], xy_b[None], (0.5 * size[2] + 1e-4)[None], yaw_b[None], ok)
        lay = C.place_objects(lay, [self.marker], xy_m[None], jnp.zeros(1), yaw_m[None], ok)
        fields = C.set_rgba(scene, fields, [self.box], BROWN_RGBA)
        fields = C.set_rgba(scene, fields, [self.marker], GREEN_RGBA)
        if self.cluttered:
            lay = C.drop_clutter(k_c, scene, lay, self.targets, self.clutter, cfg.clutter)
            fields = C.grey_fields(scene, fields, self.clutter)
        txy, tyaw = target_poses(xy_m, yaw_m, size[:2])
        return lay, fields, {"xy": txy, "yaw": tyaw, "size": size}

    def _match_each(self, scene, pstate, goal):
        xy, yaw, _ = C.object_xy_yaw(scene, pstate, [self.box])
        close = jnp.linalg.norm(goal["xy"] - xy[0], axis=-1) < self.config.pos_eps
        aligned = C.angle_diff(yaw[0], goal["yaw"]) < math.radians(self.config.rot_eps_deg)
        return close & aligned

    def progress(self, scene, pstate, fields, goal):
        return jnp.any(self._match_each(scene, pstate, goal)).astype(jnp.float32)

    def failed(self, scene, pstate, goal):
        xy, _, _ = C.object_xy_yaw(scene, pstate, self.targets)
        return ~jnp.all(C.in_workspace(xy))

    def oracle(self, key, scene, pstate, fields, obs, goal):
        del key, fields
        xy, yaw, _ = C.object_xy_yaw(scene, pstate, [self.box])
        # Of the 4 equivalent poses, the one needing the smallest turn.
        k = jnp.argmin(C.angle_diff(goal["yaw"], yaw[0]))
        p0, n_vis = C.pick_pixel(obs.segmentation, self.box)
        p1, rot, inside = C.place_action(p0, xy[0], yaw[0], goal["xy"][k], goal["yaw"][k])
        matched = jnp.any(self._match_each(scene, pstate, goal))
        valid = (n_vis >= self.config.min_visible_pixels) & inside & ~matched
        return OracleAction(p0=p0, p1=p1, rot=rot, valid=valid)


def make_task(config: AlignBoxCornerConfig, cluttered: bool) -> Task:
    return AlignBoxCorner(config, cluttered)
