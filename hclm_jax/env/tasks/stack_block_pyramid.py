"""stack-block-pyramid (Ravens) and cluttered-stack-block-pyramid (DESIGN section 6).

A static base of 5 x 15 x 0.5 cm (template ``pyramid_base``, three 5 cm pads along its local y)
lies in the left half of the workspace (y > 0); six 4 cm blocks (template ``block``, free) in
Ravens' colours lie in the right half (y < 0); all at random collision-free positions and yaws.

Goal (Ravens): a pyramid of rows 3-2-1 on the base. Slots in the base frame: bottom row on the
three pads (0, -0.05), (0, 0), (0, 0.05); middle row (0, -0.025), (0, 0.025) one block higher;
top (0, 0) two blocks higher. Ravens fixes which blocks form which row by colour (bottom:
purple, blue, green; middle: yellow, orange; top: red) and lets any block of a row fill any slot
of that row; we do the same. A block matches a slot when its xy is within ``pos_eps`` (1 cm), its
yaw within ``rot_eps`` (15 deg) of the base's modulo 90 deg (block symmetry), and (ours: Ravens
compares xy only) its height within ``z_eps`` of the slot's, so that a block on the table
beside the base never counts as a middle-row block.

Progress: shares 1/2, 1/3, 1/6 for the bottom, middle and top rows, each split evenly over the
row's slots (Ravens rewards each matched block of the current row), and a row counts only once
every row below it is complete (Ravens' goals are sequential). We recompute progress from the
state after every step, so a toppled row lowers progress (negative STP reward), where Ravens
never takes a reward back. Blocks are matched to the slots of their row one to one (the best of
all row permutations, at most 3! = 6).

The oracle (Ravens' discrete oracle): in the lowest incomplete row, of the row's blocks not yet
on a slot, take the visible one farthest from its nearest free slot (of those with a clear pick
if any, ``clutter.prefer_clear``: no clutter cube in the cup's way), pick it at its visible
pixel farthest from the mask border and place it on that slot turned to the base's yaw modulo
90 deg. The place z comes from the heightmap (the place descent stops when the held block
touches), so only xy is aimed.

``SlotStackConfig`` and ``SlotStackTask`` are shared with block-stacking (``block_stacking.py``):
a static base, free blocks, rows of slots, row shares and which blocks may fill which row.
"""
from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from hclm_jax import config_checks as check
from hclm_jax.env import layout as L
from hclm_jax.env.task import OracleAction, Task
from hclm_jax.env.tasks import clutter as C
from hclm_jax.env.tasks.base import TaskConfig

NAME = "stack-block-pyramid"
BLOCK_HALF = 0.02  # half size (m) of a 4 cm block
BASE_TOP = 0.005  # height (m) of the top of the 0.5 cm base
# Ravens' utils.COLORS (RGB in [0, 1]).
RAVENS_COLORS = {
    "blue": (78 / 255, 121 / 255, 167 / 255),
    "red": (255 / 255, 87 / 255, 89 / 255),
    "green": (89 / 255, 169 / 255, 79 / 255),
    "orange": (242 / 255, 142 / 255, 43 / 255),
    "yellow": (237 / 255, 201 / 255, 72 / 255),
    "purple": (176 / 255, 122 / 255, 161 / 255),
    "pink": (255 / 255, 157 / 255, 167 / 255),
    "cyan": (118 / 255, 183 / 255, 178 / 255),
    "brown": (156 / 255, 117 / 255, 95 / 255),
    "gray": (186 / 255, 176 / 255, 172 / 255),
}
PYRAMID_COLORS = ("purple", "blue", "green", "yellow", "orange", "red")  # Ravens, by row
BASE_HALF_XY = (0.025, 0.075)  # half footprint (m) of the base, local x and y


@dataclasses.dataclass(frozen=True)
class SlotStackConfig(TaskConfig):
    """Settings of a slot-stacking task (stack-block-pyramid, block-stacking); ``TaskConfig``
    documents the common fields.

    Attributes:
      max_steps: 12 (Ravens' stack-block-pyramid; DESIGN section 6 for block-stacking).
      cluttered_max_steps: 20 (ours, DESIGN section 6).
      edge_margin: 0.03 m, in [0, 0.1].
      pos_eps: xy tolerance (m) of a block on a slot (Ravens: 0.01; > 0).
      rot_eps_deg: yaw tolerance (degrees) modulo 90 deg (Ravens: 15; > 0); used where the
        layout checks rotation (``SlotLayout.check_rotation``).
      z_eps: height tolerance (m) of a block on a slot (ours: half a block; > 0).
      block_clearance: clearance radius (m) of each block's centre from the others' (ours; at
        least a 4 cm block's footprint radius, 2.83 cm).
    """

    max_steps: int = 12
    cluttered_max_steps: int = 20
    edge_margin: float = 0.03
    pos_eps: float = 0.01
    rot_eps_deg: float = 15.0
    z_eps: float = 0.02
    block_clearance: float = 0.035

    def __post_init__(self):
        super().__post_init__()
        check.above(self, "pos_eps", 0, unit="m")
        check.above(self, "rot_eps_deg", 0)
        check.above(self, "z_eps", 0, unit="m")
        check.in_range(self, "edge_margin", 0, 0.1, unit="m")
        radius = 2 ** 0.5 * BLOCK_HALF
        check.require(self, "block_clearance", self.block_clearance >= radius,
                      f">= {radius:.4f} m (a block's footprint radius)")


@dataclasses.dataclass(frozen=True)
class StackBlockPyramidConfig(SlotStackConfig):
    """Settings of stack-block-pyramid: those of ``SlotStackConfig``, with its defaults."""


def default_config() -> StackBlockPyramidConfig:
    return StackBlockPyramidConfig()


@dataclasses.dataclass(frozen=True)
class SlotLayout:
    """Static geometry of a slot-stacking goal.

    Attributes:
      base_template: template of the static base.
      base_half_xy: half footprint of the base (local x, y), m.
      slots: [S, 3] slot centres (block centres) in the base frame, m.
      rows: slot indices of each row, bottom first.
      row_blocks: block indices (0-based among the task's blocks) allowed in each row.
      shares: progress share of each row (sum 1).
      check_rotation: whether a match needs the block's yaw within rot_eps of the base's
        (modulo 90 deg).
    """

    base_template: str
    base_half_xy: tuple[float, float]
    slots: tuple[tuple[float, float, float], ...]
    rows: tuple[tuple[int, ...], ...]
    row_blocks: tuple[tuple[int, ...], ...]
    shares: tuple[float, ...]
    check_rotation: bool

    @property
    def n_blocks(self) -> int:
        return 1 + max(b for r in self.row_blocks for b in r)


def level_z(level: int) -> float:
    """Height (m) of the centre of a 4 cm block on level ``level`` (0: on the base) of a stack."""
    return BASE_TOP + BLOCK_HALF + 2 * BLOCK_HALF * level


PYRAMID = SlotLayout(
    base_template="pyramid_base",
    base_half_xy=BASE_HALF_XY,
    slots=((0.0, -0.05, level_z(0)), (0.0, 0.0, level_z(0)), (0.0, 0.05, level_z(0)),
           (0.0, -0.025, level_z(1)), (0.0, 0.025, level_z(1)), (0.0, 0.0, level_z(2))),
    rows=((0, 1, 2), (3, 4), (5,)),
    row_blocks=((0, 1, 2), (3, 4), (5,)),
    shares=(1 / 2, 1 / 3, 1 / 6),
    check_rotation=True,
)


def slot_matches(xyz, yaw, slots_xyz, slot_yaw, pos_eps, z_eps, rot_eps, check_rotation: bool):
    """Which block sits on which slot: bool [M, S].

    Args:
      xyz: [M, 3] block centres; yaw: [M] block yaws.
      slots_xyz: [S, 3] slot centres (world); slot_yaw: [] target yaw.
      pos_eps, z_eps: xy and height tolerances (m); rot_eps: yaw tolerance (rad), modulo 90 deg.
    """
    dxy = jnp.linalg.norm(xyz[:, None, :2] - slots_xyz[None, :, :2], axis=-1)
    dz = jnp.abs(xyz[:, None, 2] - slots_xyz[None, :, 2])
    ok = (dxy < pos_eps) & (dz < z_eps)
    if check_rotation:
        ok = ok & (C.angle_diff(yaw, slot_yaw, math.pi / 2) < rot_eps)[:, None]
    return ok


def row_fill(match, rows, row_blocks) -> jax.Array:
    """Slots of each row filled by distinct allowed blocks (best one-to-one assignment): [R] int32.

    Args:
      match: bool [M, S] from ``slot_matches``.
      rows: static slot indices per row; row_blocks: static allowed block indices per row.
    """
    out = []
    for slots, blocks in zip(rows, row_blocks):
        best = jnp.int32(0)
        for perm in itertools.permutations(blocks, min(len(slots), len(blocks))):
            n = sum(match[b, s].astype(jnp.int32) for b, s in zip(perm, slots))
            best = jnp.maximum(best, n)
        out.append(best)
    return jnp.stack(out)


def stack_progress(fill, rows, shares) -> jax.Array:
    """Progress in [0, 1] from per-row fills [R]: row k's share times its filled fraction, counted
    only when every row below k is complete (float32 [])."""
    total = jnp.float32(0.0)
    below_complete = jnp.bool_(True)
    for k, slots in enumerate(rows):
        frac = fill[k].astype(jnp.float32) / len(slots)
        total = total + jnp.where(below_complete, shares[k] * frac, 0.0)
        below_complete = below_complete & (fill[k] >= len(slots))
    return total


def slots_world(geom: SlotLayout, base_xy, base_yaw):
    """Slot centres in the world: [S, 3]."""
    local = jnp.asarray(geom.slots, jnp.float32)
    xy = base_xy[None, :] + local[:, :2] @ C.rot2(base_yaw).T
    return jnp.concatenate([xy, local[:, 2:]], axis=1)


class SlotStackTask(Task):
    """Blocks stacked on slots of a static base, row by row (stack-block-pyramid, block-stacking).

    Goal: {"slots": [S, 3] world slot centres, "yaw": [] base yaw}.
    """

    def __init__(self, name: str, geom: SlotLayout, config: SlotStackConfig, cluttered: bool, colors_rgb,
                 random_colors: bool):
        self.config, self.cluttered, self.geom = config, bool(cluttered), geom
        n = geom.n_blocks
        base = ((geom.base_template, 1), ("block", n))
        (self.name, self.pool, self.clutter, self.max_steps,
         self.reset_settle_steps) = config.version(name, base, cluttered)
        self.base_obj = 0
        self.blocks = np.arange(1, 1 + n, dtype=np.int32)
        self.targets = self.blocks
        self.max_half_extent = None
        self.colors = np.asarray(colors_rgb, np.float32)  # [n or more, 3]
        self.random_colors = random_colors
        # Static row structure as arrays: slot row [S], allowed[block, slot].
        s = len(geom.slots)
        self.slot_row = np.zeros(s, np.int32)
        allowed = np.zeros((n, s), bool)
        for k, (slots, blocks) in enumerate(zip(geom.rows, geom.row_blocks)):
            self.slot_row[list(slots)] = k
            allowed[np.ix_(list(blocks), list(slots))] = True
        self.allowed = allowed

    # -- episode ---------------------------------------------------------------------------
    def init(self, key, scene, fields):
        cfg, geom = self.config, self.geom
        k_yaw, k_base, k_xy, k_byaw, k_col, k_c = jax.random.split(key, 6)
        n = len(self.blocks)
        # Base: a uniform yaw, then a uniform centre whose rotated footprint keeps edge_margin.
        yaw_b = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        hx, hy = geom.base_half_xy
        c, s = jnp.abs(jnp.cos(yaw_b)), jnp.abs(jnp.sin(yaw_b))
        ext = jnp.stack([c * hx + s * hy, s * hx + c * hy]) + cfg.edge_margin
        lo, hi = C.half_box(0.0, static=True)
        xy_b = jax.random.uniform(k_base, (2,), minval=lo + ext, maxval=hi - ext)
        r = cfg.block_clearance
        lo, hi = C.half_box(r + cfg.edge_margin, static=False)
        xy, ok = L.sample_positions(k_xy, jnp.full(n, r), lo, hi)
        yaw = jax.random.uniform(k_byaw, (n,), minval=-jnp.pi, maxval=jnp.pi)
        lay = L.parked_layout(scene)
        lay = C.place_objects(lay, [self.base_obj], xy_b[None], jnp.zeros(1), yaw_b[None], jnp.ones(1, bool))
        lay = C.place_objects(lay, self.blocks, xy, C.rest_z(scene, self.blocks), yaw, ok)
        colors = jnp.asarray(self.colors)
        if self.random_colors:
            colors = colors[jax.random.permutation(k_col, colors.shape[0])]
        rgba = jnp.concatenate([colors[:n], jnp.ones((n, 1), jnp.float32)], axis=1)
        fields = C.set_rgba(scene, fields, self.blocks, rgba)
        if self.cluttered:
            lay = C.drop_clutter(k_c, scene, lay, self.targets, self.clutter, cfg.clutter)
            fields = C.grey_fields(scene, fields, self.clutter)
        goal = {"slots": slots_world(geom, xy_b, yaw_b), "yaw": yaw_b}
        return lay, fields, goal

    def block_state(self, scene, pstate):
        """Block centres [M, 3] and yaws [M]."""
        xy, yaw, z = C.object_xy_yaw(scene, pstate, self.blocks)
        return jnp.concatenate([xy, z[:, None]], axis=1), yaw

    def matches(self, xyz, yaw, goal):
        """bool [M, S]: block i on slot j (and allowed there)."""
        cfg = self.config
        m = slot_matches(xyz, yaw, goal["slots"], goal["yaw"], cfg.pos_eps, cfg.z_eps,
                         math.radians(cfg.rot_eps_deg), self.geom.check_rotation)
        return m & jnp.asarray(self.allowed)

    def progress_of(self, xyz, yaw, goal):
        """Progress from block poses (pure; for constructed states): float32 []."""
        fill = row_fill(self.matches(xyz, yaw, goal), self.geom.rows, self.geom.row_blocks)
        return stack_progress(fill, self.geom.rows, self.geom.shares)

    def progress(self, scene, pstate, fields, goal):
        xyz, yaw = self.block_state(scene, pstate)
        return self.progress_of(xyz, yaw, goal)

    def failed(self, scene, pstate, goal):
        xy, _, _ = C.object_xy_yaw(scene, pstate, self.targets)
        return ~jnp.all(C.in_workspace(xy))

    def oracle(self, key, scene, pstate, fields, obs, goal):
        del key, fields
        geom = self.geom
        xyz, yaw = self.block_state(scene, pstate)
        m = self.matches(xyz, yaw, goal)  # [M, S]
        fill = row_fill(m, geom.rows, geom.row_blocks)
        sizes = jnp.asarray([len(r) for r in geom.rows])
        incomplete = fill < sizes
        row = jnp.where(jnp.any(incomplete), jnp.argmax(incomplete), len(geom.rows))
        slot_row = jnp.asarray(self.slot_row)
        # Ravens: matched blocks and the slots they fill drop out; blocks already on a slot of a
        # complete row (or of the current row) are matched.
        on_done = jnp.any(m & (slot_row <= row)[None, :], axis=1)
        taken = jnp.any(m, axis=0)
        free = (slot_row == row) & ~taken  # [S]
        allowed_now = jnp.any(jnp.asarray(self.allowed) & (slot_row == row)[None, :], axis=1)
        pix, n_vis, clear = C.pick_pixels(obs.segmentation, obs.height, self.blocks)
        cand = C.prefer_clear(allowed_now & ~on_done & (n_vis >= self.min_visible_pixels)
                              & jnp.any(free), clear)
        dist = jnp.linalg.norm(xyz[:, None, :] - goal["slots"][None, :, :], axis=-1)
        dist = jnp.where(free[None, :], dist, jnp.inf)
        nearest = jnp.argmin(dist, axis=1)
        i = jnp.argmax(jnp.where(cand, jnp.min(dist, axis=1), -jnp.inf))
        j = nearest[i]
        p0 = pix[i]
        p1, rot, inside = C.place_action(p0, xyz[i, :2], yaw[i], goal["slots"][j, :2], goal["yaw"],
                                         math.pi / 2)
        return OracleAction(p0=p0, p1=p1, rot=rot, valid=jnp.any(cand) & inside)

    min_visible_pixels = 16  # the oracle needs this many visible pixels of a block (ours)


def make_task(config: StackBlockPyramidConfig, cluttered: bool) -> Task:
    colors = [RAVENS_COLORS[c] for c in PYRAMID_COLORS]
    return SlotStackTask(NAME, PYRAMID, config, cluttered, colors, random_colors=False)
