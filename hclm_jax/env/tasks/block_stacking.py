"""block-stacking and cluttered-block-stacking (ours: Ravens has no such task; DESIGN section 6).

A static 5 x 5 x 0.5 cm pad (template ``stacking_base``) lies in the left half of the workspace
(y > 0); three 4 cm blocks (template ``block``, free) in the right half (y < 0), at random
collision-free positions and yaws, coloured with three distinct Ravens colours drawn per episode
(ours). Goal: a tower of all three blocks on the pad, in any order: level k (k = 0, 1, 2) is the
block centre at the pad's xy, ``z = 0.005 + 0.02 + 0.04 k``; a block fills a level when its xy
is within ``pos_eps`` (1 cm) and its height within ``z_eps`` of it. Rotation is ignored (ours: a
tower needs none). Progress: 1/3 per level, each level counted only once every level below is
filled, so a toppled tower lowers progress.

The oracle is the pyramid's (``stack_block_pyramid.SlotStackTask``): the visible block not yet in
the tower farthest from the next free level goes there, turned to the pad's yaw modulo 90 deg
(a neat tower; not required by the goal).
"""
from __future__ import annotations

import dataclasses

from hclm_jax.env.task import Task
from hclm_jax.env.tasks import stack_block_pyramid as P

NAME = "block-stacking"
# Ravens' colours the blocks are drawn from (ours: every colour but grey, the clutter's, and
# brown, Ravens' box colour).
BLOCK_COLORS = ("blue", "red", "green", "orange", "yellow", "purple", "pink", "cyan")

TOWER = P.SlotLayout(
    base_template="stacking_base",
    base_half_xy=(0.025, 0.025),
    slots=tuple((0.0, 0.0, P.level_z(k)) for k in range(3)),
    rows=((0,), (1,), (2,)),
    row_blocks=((0, 1, 2),) * 3,
    shares=(1 / 3, 1 / 3, 1 / 3),
    check_rotation=False,
)


@dataclasses.dataclass(frozen=True)
class BlockStackingConfig(P.SlotStackConfig):
    """Settings of block-stacking (all ours; Ravens has no such task): those of
    ``stack_block_pyramid.SlotStackConfig``, with its defaults. ``pos_eps`` is as Ravens'
    stacking tasks (0.01 m); ``rot_eps_deg`` is unused (the goal ignores rotation) and kept for a
    uniform config; ``max_steps`` 12 and ``cluttered_max_steps`` 20 are DESIGN section 6's.
    """


def default_config() -> BlockStackingConfig:
    return BlockStackingConfig()


def make_task(config: BlockStackingConfig, cluttered: bool) -> Task:
    colors = [P.RAVENS_COLORS[c] for c in BLOCK_COLORS]
    return P.SlotStackTask(NAME, TOWER, config, cluttered, colors, random_colors=True)
