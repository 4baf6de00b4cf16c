"""packing-boxes (Ravens) and cluttered-packing-boxes (DESIGN section 6).

A static container (template ``container``: 2 mm floor and four 2 mm walls, 5 cm tall) of outer
size U(5, 30) x U(5, 30) cm (Ravens' zone size) lies in the left half of the workspace (y > 0);
its floor and walls are resized per episode through ``ModelFields`` (geom_size, geom_pos,
geom_rbound, geom_aabb). Boxes (template ``box``, free) come from a recursive random split of
the container (Ravens): the zone shrunk by ``inset`` (1 cm) per side is cut, along an axis
longer than twice ``min_box`` (5 cm) chosen uniformly, at a uniform position leaving at least
``min_box`` on each side, with ``split_margin`` (1 cm) between the two halves; every box is
5 cm tall. Ravens recurses until no box can be split; our pool holds ``max_boxes`` (12) boxes,
so the split is a fixed-length loop that always splits the largest splittable box and stops
when none is left or the pool is full (ours: a full split of a large container could give up
to 25 boxes; capping the count keeps the largest boxes above 5 cm and balanced). Unused boxes
stay parked at their template size. The boxes then lie in the right half at random
collision-free positions (largest first, each with the clearance of its footprint radius) and
random yaws; a box for which no free spot is found stays parked and leaves the goal (so the
count shrinks; rare, since the boxes cover at most 0.08 of the 0.25 m^2 half). Ours, as in
block-insertion: each box's yaw differs from the container's by a multiple of the 10-degree
place bin (``yaw_bins``), since 5 deg of error swings a 14 cm box by 6 mm, more than the 5 mm
gaps of the split.

Goal (Ravens' zone metric): the fraction of all the boxes' points inside the container's
footprint (its outer rectangle, xy only). Ravens samples points on a 2 cm grid over each box;
we sample ``points_per_side`` x ``points_per_side`` cell centres of each box's footprint in the
box frame (rotated by its full orientation) and weight each box by its footprint area, which is
the same as a uniform density of points. Progress = that fraction; success at > 0.99.

The oracle (Ravens places boxes at the split solution): of the boxes not yet fully inside, take
the visible one farthest from its split pose, pick it at its visible pixel farthest from the
mask border and place it at its split pose (symmetry 180 deg).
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
from hclm_jax.env.tasks.stack_block_pyramid import RAVENS_COLORS

NAME = "packing-boxes"
BOX_COLORS = tuple(c for c in RAVENS_COLORS if c != "brown")  # Ravens: every colour but brown
CONTAINER_RGBA = (0.9, 0.6, 0.3, 1.0)


@dataclasses.dataclass(frozen=True)
class PackingBoxesConfig(TaskConfig):
    """Settings of packing-boxes (``TaskConfig`` documents the common fields).

    Attributes:
      max_steps: 20 (Ravens).
      cluttered_max_steps: 30 (ours, DESIGN section 6).
      zone_min, zone_max: range (m) of the container's outer sides (Ravens: 0.05, 0.3;
        0 < zone_min <= zone_max <= 0.4).
      zone_height: container and box height (m) (Ravens: 0.05).
      wall: thickness (m) of the container's walls and floor (DESIGN: 2 mm).
      inset: the split region is the zone shrunk by this (m) per side (Ravens: 0.01; > 0, and
        2 inset < zone_min).
      min_box: smallest box side (m) a split may leave (Ravens' min_object_dim: 0.05).
      split_margin: gap (m) between the two halves of a split (Ravens: 0.01; in [0, min_box)).
      max_boxes: boxes in the pool, the most an episode can have (ours; in [1, 32]).
      box_density: mass per volume (kg/m^3, > 0) of the boxes (ours: the box template's 0.1 kg
        at 10 x 10 x 3.5 cm).
      yaw_bins: each box's yaw minus the container's is a multiple of 2 pi / yaw_bins (ours);
        0 draws independent yaws (>= 0).
      points_per_side: zone-metric sample points per box side (ours; >= 2).
      done_fraction: the oracle counts a box as packed above this fraction inside (ours).
      box_clearance: clearance (m) added to each box's footprint radius when boxes are laid out.
      min_visible_pixels: the oracle needs this many visible pixels of a box (ours).
      timestep_divisor: 2 (ours, session 12): physics at 2.5 ms instead of 5 ms, control steps
        still 10 ms. At 5 ms a push that strikes a small light box (5-6 cm, 36-60 g) near its
        vertical edge drove it into the mat and made it fly (0.4 % of random primitives, some
        of them non-finite; docs/design-notes.md "Fuzzing"); at 2.5 ms the fuzzer found none.
        It doubles the physics steps of a primitive on this task only.
    """

    max_steps: int = 20
    cluttered_max_steps: int = 30
    zone_min: float = 0.05
    zone_max: float = 0.3
    zone_height: float = 0.05
    wall: float = 0.002
    inset: float = 0.01
    min_box: float = 0.05
    split_margin: float = 0.01
    max_boxes: int = 12
    box_density: float = 286.0
    yaw_bins: int = ws.PLACE_ROTATIONS
    points_per_side: int = 8
    done_fraction: float = 0.99
    box_clearance: float = 0.01
    min_visible_pixels: int = 16
    timestep_divisor: int = 2

    def __post_init__(self):
        super().__post_init__()
        check.require(self, "zone_min/zone_max", 0 < self.zone_min <= self.zone_max <= 0.4,
                      "0 < zone_min <= zone_max <= 0.4 m", (self.zone_min, self.zone_max))
        check.require(self, "inset", 0 < 2 * self.inset < self.zone_min,
                      f"> 0 and < zone_min / 2 = {self.zone_min / 2} m (room in the smallest zone)")
        check.at_least(self, "split_margin", 0, unit="m")
        check.require(self, "split_margin", self.split_margin < self.min_box,
                      f"< min_box = {self.min_box} m")
        check.in_range(self, "max_boxes", 1, 32)
        check.at_least(self, "points_per_side", 2)
        check.at_least(self, "yaw_bins", 0)
        check.above(self, "box_density", 0, unit="kg/m^3")


def default_config() -> PackingBoxesConfig:
    return PackingBoxesConfig()


def split_boxes(key, region_half, config: PackingBoxesConfig):
    """Recursive random split of a rectangle into at most ``max_boxes`` boxes (Ravens' KD split).

    Args:
      key: PRNG key.
      region_half: [2] half sides (m) of the region, centred at the origin.
    Returns:
      (lo [K, 2], hi [K, 2], n []): box corners in the region's frame; boxes n..K-1 are unused.
    """
    k = config.max_boxes
    mn, gap = config.min_box, config.split_margin
    lo = jnp.zeros((k, 2), jnp.float32).at[0].set(-region_half)
    hi = jnp.zeros((k, 2), jnp.float32).at[0].set(region_half)

    def body(t, carry):
        lo, hi, n = carry
        k_axis, k_cut = jax.random.split(jax.random.fold_in(key, t))
        ext = hi - lo
        axes = ext > 2 * mn  # [K, 2]
        can = (jnp.arange(k) < n) & jnp.any(axes, axis=1)
        i = jnp.argmax(jnp.where(can, ext[:, 0] * ext[:, 1], -1.0))
        go = can[i] & (n < k)
        both = axes[i, 0] & axes[i, 1]
        axis = jnp.where(both, jax.random.bernoulli(k_axis).astype(jnp.int32), jnp.where(axes[i, 0], 0, 1))
        cut = lo[i, axis] + mn + jax.random.uniform(k_cut) * (ext[i, axis] - 2 * mn)
        j = jnp.minimum(n, k - 1)
        lo2 = lo.at[j].set(lo[i].at[axis].set(cut + gap / 2))
        hi2 = hi.at[j].set(hi[i]).at[i, axis].set(cut - gap / 2)
        return jnp.where(go, lo2, lo), jnp.where(go, hi2, hi), n + go.astype(jnp.int32)

    lo, hi, n = jax.lax.fori_loop(0, k - 1, body, (lo, hi, jnp.int32(1)))
    return lo, hi, n


def zone_fractions(box_pos, box_mat, box_half_xy, zone_xy, zone_yaw, zone_half, n: int):
    """Fraction of each box's footprint sample points inside the zone rectangle: [K].

    Args:
      box_pos: [K, 3] box centres; box_mat: [K, 3, 3] orientations (world from box).
      box_half_xy: [K, 2] half footprints.
      zone_xy: [2], zone_yaw: [], zone_half: [2] the zone rectangle (xy only).
      n: sample points per side (cell centres of an n x n grid).
    """
    g = (jnp.arange(n, dtype=jnp.float32) + 0.5) / n * 2.0 - 1.0  # [n] in (-1, 1)
    gx, gy = jnp.meshgrid(g, g, indexing="ij")
    unit = jnp.stack([gx.ravel(), gy.ravel(), jnp.zeros(n * n)], axis=-1)  # [P, 3]
    local = unit[None] * jnp.concatenate([box_half_xy, jnp.zeros_like(box_half_xy[:, :1])], -1)[:, None]
    world = box_pos[:, None, :] + jnp.einsum("kij,kpj->kpi", box_mat, local)  # [K, P, 3]
    rel = (world[..., :2] - zone_xy) @ C.rot2(zone_yaw)  # row vector times R = R^T applied
    inside = (jnp.abs(rel[..., 0]) < zone_half[0]) & (jnp.abs(rel[..., 1]) < zone_half[1])
    inside = inside & (world[..., 2] < ws.Z_BOUNDS[1])
    return jnp.mean(inside.astype(jnp.float32), axis=-1)


def packed_fraction(fractions, box_half_xy, active):
    """Area-weighted fraction of all active boxes' points inside the zone (float32 [])."""
    w = jnp.where(active, box_half_xy[:, 0] * box_half_xy[:, 1], 0.0)
    return jnp.sum(w * fractions) / jnp.maximum(jnp.sum(w), 1e-12)


class PackingBoxes(Task):
    """The packing-boxes task; ``cluttered`` adds the grey cubes.

    Goal: {"zone_xy": [2], "zone_yaw": [], "zone_half": [2], "box_half": [K, 3],
    "target_xy": [K, 2], "active": [K] bool}.
    """

    def __init__(self, config: PackingBoxesConfig, cluttered: bool):
        self.config, self.cluttered = config, bool(cluttered)
        k = config.max_boxes
        base = (("container", 1), ("box", k))
        (self.name, self.pool, self.clutter, self.max_steps,
         self.reset_settle_steps) = config.version(NAME, base, cluttered)
        self.container = 0
        self.boxes = np.arange(1, 1 + k, dtype=np.int32)
        self.targets = self.boxes
        h = config.zone_height / 2
        side = config.zone_max / 2 - config.inset
        self.max_half_extent = {"box": (side, side, h), "container": (config.zone_max / 2,) * 2 + (h,)}

    # -- per-episode geometry --------------------------------------------------------------
    def _container_fields(self, scene, fields, zone_half):
        """Resize floor and walls (template order: floor, wall_px, wall_nx, wall_py, wall_ny)."""
        cfg = self.config
        t, h = cfg.wall / 2, cfg.zone_height / 2
        sx, sy = zone_half[0], zone_half[1]
        z = jnp.float32(0.0)
        size = jnp.stack([
            jnp.stack([sx, sy, z + t]),
            jnp.stack([z + t, sy, z + h]), jnp.stack([z + t, sy, z + h]),
            jnp.stack([sx - 2 * t, z + t, z + h]), jnp.stack([sx - 2 * t, z + t, z + h]),
        ])
        pos = jnp.stack([
            jnp.stack([z, z, z + t]),
            jnp.stack([sx - t, z, z + h]), jnp.stack([-(sx - t), z, z + h]),
            jnp.stack([z, sy - t, z + h]), jnp.stack([z, -(sy - t), z + h]),
        ])
        return _resize(scene, fields, scene.ids.object_geoms[self.container], size, pos)

    def init(self, key, scene, fields):
        cfg = self.config
        k_zone, k_zyaw, k_zxy, k_split, k_rel, k_xy, k_col, k_c = jax.random.split(key, 8)
        kb = cfg.max_boxes
        zone_half = jax.random.uniform(k_zone, (2,), minval=cfg.zone_min, maxval=cfg.zone_max) / 2
        zone_yaw = jax.random.uniform(k_zyaw, (), minval=-jnp.pi, maxval=jnp.pi)
        c, s = jnp.abs(jnp.cos(zone_yaw)), jnp.abs(jnp.sin(zone_yaw))
        ext = jnp.stack([c * zone_half[0] + s * zone_half[1], s * zone_half[0] + c * zone_half[1]])
        lo, hi = C.half_box(cfg.edge_margin, static=True)
        zone_xy = jax.random.uniform(k_zxy, (2,), minval=lo + ext, maxval=hi - ext)

        blo, bhi, n = split_boxes(k_split, zone_half - cfg.inset, cfg)
        used = jnp.arange(kb) < n
        half_xy = jnp.where(used[:, None], (bhi - blo) / 2, 0.0)
        centre = (blo + bhi) / 2
        target_xy = zone_xy + centre @ C.rot2(zone_yaw).T

        # Yaws: a multiple of the place bin away from the container's (see the module docstring).
        if cfg.yaw_bins:
            rel = jax.random.randint(k_rel, (kb,), 0, cfg.yaw_bins) * (2 * jnp.pi / cfg.yaw_bins)
        else:
            rel = jax.random.uniform(k_rel, (kb,), minval=-jnp.pi, maxval=jnp.pi)
        yaw = ws.wrap_angle(zone_yaw + rel)
        # Layout largest first; unused boxes sample far away so that they block nothing.
        radius = jnp.linalg.norm(half_xy, axis=-1) + cfg.box_clearance
        c, s = jnp.abs(jnp.cos(yaw)), jnp.abs(jnp.sin(yaw))
        bext = jnp.stack([c * half_xy[:, 0] + s * half_xy[:, 1], s * half_xy[:, 0] + c * half_xy[:, 1]], -1)
        lo, hi = C.half_box(cfg.edge_margin, static=False)
        far = jnp.stack([100.0 + 10.0 * jnp.arange(kb), jnp.full(kb, 100.0)], -1)
        low = jnp.where(used[:, None], lo + bext, far)
        high = jnp.where(used[:, None], jnp.maximum(hi - bext, lo + bext), far)
        order = jnp.argsort(-jnp.where(used, half_xy[:, 0] * half_xy[:, 1], -1.0))
        xy_s, ok_s = L.sample_positions(k_xy, jnp.where(used, radius, 0.0)[order], low[order], high[order])
        inv = jnp.argsort(order)
        xy, ok = xy_s[inv], ok_s[inv]
        active = used & ok

        h = cfg.zone_height / 2
        default_half = jnp.asarray(scene.mj_model.geom_size[scene.ids.object_geoms[self.boxes[0]][0]], jnp.float32)
        box_half = jnp.where(active[:, None], jnp.concatenate([half_xy, jnp.full((kb, 1), h)], -1), default_half)
        lay = L.parked_layout(scene)
        lay = C.place_objects(lay, [self.container], zone_xy[None], jnp.zeros(1), zone_yaw[None], jnp.ones(1, bool))
        lay = C.place_objects(lay, self.boxes, xy, jnp.full(kb, h + 1e-4), yaw, active)

        geoms = np.array([scene.ids.object_geoms[b][0] for b in self.boxes], np.int32)
        mass = cfg.box_density * 8.0 * jnp.prod(box_half, axis=-1)
        fields = _resize(scene, fields, geoms, box_half, None, mass)
        fields = self._container_fields(scene, fields, zone_half)
        colors = jnp.asarray([RAVENS_COLORS[c] for c in BOX_COLORS], jnp.float32)
        pick = jax.random.randint(k_col, (kb,), 0, len(BOX_COLORS))
        fields = C.set_rgba(scene, fields, self.boxes, jnp.concatenate([colors[pick], jnp.ones((kb, 1))], 1))
        fields = C.set_rgba(scene, fields, [self.container], CONTAINER_RGBA)
        if self.cluttered:
            lay = C.drop_clutter(k_c, scene, lay, self.targets, self.clutter, cfg.clutter)
            fields = C.grey_fields(scene, fields, self.clutter)
        goal = {"zone_xy": zone_xy, "zone_yaw": zone_yaw, "zone_half": zone_half, "box_half": box_half,
                "target_xy": target_xy, "active": active}
        return lay, fields, goal

    # -- goal --------------------------------------------------------------------------------
    def fractions(self, scene, pstate, goal):
        """Fraction of each box's points inside the container footprint: [K]."""
        b = scene.ids.body[self.boxes]
        d = pstate.data
        return zone_fractions(d.xpos[b], d.xmat[b], goal["box_half"][:, :2], goal["zone_xy"],
                              goal["zone_yaw"], goal["zone_half"], self.config.points_per_side)

    def progress(self, scene, pstate, fields, goal):
        return packed_fraction(self.fractions(scene, pstate, goal), goal["box_half"][:, :2], goal["active"])

    def failed(self, scene, pstate, goal):
        xy, _, _ = C.object_xy_yaw(scene, pstate, self.boxes)
        return ~jnp.all(C.in_workspace(xy) | ~goal["active"])

    def oracle(self, key, scene, pstate, fields, obs, goal):
        del key, fields
        cfg = self.config
        xy, yaw, _ = C.object_xy_yaw(scene, pstate, self.boxes)
        packed = self.fractions(scene, pstate, goal) > cfg.done_fraction
        pix, n_vis, clear = C.pick_pixels(obs.segmentation, obs.height, self.boxes)
        cand = C.prefer_clear(goal["active"] & ~packed & (n_vis >= cfg.min_visible_pixels), clear)
        dist = jnp.linalg.norm(xy - goal["target_xy"], axis=-1)
        i = jnp.argmax(jnp.where(cand, dist, -jnp.inf))
        p0 = pix[i]
        p1, rot, inside = C.place_action(p0, xy[i], yaw[i], goal["target_xy"][i], goal["zone_yaw"], math.pi)
        return OracleAction(p0=p0, p1=p1, rot=rot, valid=jnp.any(cand) & inside)


def _resize(scene, fields, geom_ids, half_sizes, positions=None, masses=None):
    """``scene.resize_boxes`` on ``ModelFields``: sizes, bounding radius and box, positions and
    masses (with a uniform-box inertia) of the given geoms."""
    return scene_lib.resize_boxes(fields, geom_ids, half_sizes, positions, masses,
                                  geom_bodyid=scene.mj_model.geom_bodyid)


def make_task(config: PackingBoxesConfig, cluttered: bool) -> Task:
    return PackingBoxes(config, cluttered)
