"""``TaskConfig``: the settings every task of the registry has (DESIGN section 6).

Each task module's config subclasses it, keeps only its own fields and sets its own episode
lengths (Ravens' for the clean task, DESIGN section 6's for the cluttered one) and, where it
differs, its ``edge_margin``. Fields of a subclass follow the base's (dataclass order). The
base also derives what a ``Task`` needs from these fields for either version of the task:
its object pool, the clutter cubes' indices, the episode length and the reset's settling.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from hclm_jax import config_checks as check
from hclm_jax.env.tasks import clutter as C


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Settings common to every task (subclasses give ``max_steps`` and
    ``cluttered_max_steps`` their defaults).

    Attributes:
      max_steps: episode length of the clean task (>= 1).
      cluttered_max_steps: episode length of the cluttered task (>= 1).
      edge_margin: clearance (m) between an object's footprint and the workspace edge or the
        y = 0 line between the halves (ours: keeps everything reachable and fully in view);
        default 0.02.
      clutter: grey cubes of the cluttered version (default ``ClutterConfig()``: 6 cubes).
      timestep_divisor: the task's physics step is ``SceneConfig.timestep`` divided by this,
        the control step unchanged (``Task.timestep_divisor``; ours, >= 1): 1 for every task but
        packing-boxes (its subclass documents why).
    """

    max_steps: int
    cluttered_max_steps: int
    edge_margin: float = 0.02
    clutter: C.ClutterConfig = C.ClutterConfig()
    timestep_divisor: int = 1

    def __post_init__(self):
        check.at_least(self, "max_steps", 1)
        check.at_least(self, "cluttered_max_steps", 1)
        check.at_least(self, "timestep_divisor", 1)

    def pool(self, base_pool, cluttered: bool) -> tuple[tuple[str, int], ...]:
        """The task's object pool: ``base_pool``, then the clutter cubes if ``cluttered``."""
        return tuple(base_pool) + (C.clutter_pool(self.clutter) if cluttered else ())

    def clutter_objects(self, base_pool, cluttered: bool) -> np.ndarray:
        """int32 [K] object indices of the clutter cubes in ``pool(base_pool, cluttered)``
        (K = 0 on the clean task)."""
        return C.clutter_objects(base_pool, self.clutter) if cluttered else np.zeros(0, np.int32)

    def episode_steps(self, cluttered: bool) -> int:
        """``cluttered_max_steps`` on the cluttered task, else ``max_steps``."""
        return self.cluttered_max_steps if cluttered else self.max_steps

    def reset_settle_steps(self, cluttered: bool) -> int:
        """Control steps of settling after reset: the clutter's ``settle_steps``, 0 if clean."""
        return self.clutter.settle_steps if cluttered else 0

    def version(self, name: str, base_pool, cluttered: bool) -> "TaskVersion":
        """What a ``Task`` of ``name`` derives from this config for its clean or cluttered
        version (its constructor assigns the fields to itself)."""
        return TaskVersion(name=("cluttered-" if cluttered else "") + name,
                           pool=self.pool(base_pool, cluttered),
                           clutter=self.clutter_objects(base_pool, cluttered),
                           max_steps=self.episode_steps(cluttered),
                           reset_settle_steps=self.reset_settle_steps(cluttered))


class TaskVersion(NamedTuple):
    """A task version's registry name, object pool, clutter indices, episode length and reset
    settling (``TaskConfig.version``)."""

    name: str
    pool: tuple[tuple[str, int], ...]
    clutter: np.ndarray
    max_steps: int
    reset_settle_steps: int
