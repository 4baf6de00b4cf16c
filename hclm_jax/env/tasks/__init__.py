"""Registry of the twelve ClutteredRavens tasks (DESIGN section 6).

``make(name, config=None)`` builds a task by name; ``names()`` lists the valid names. Each base
task lives in its own module (``MODULES``), which exports ``default_config()`` (a fresh typed
config object) and ``make_task(config, cluttered: bool) -> Task``. The cluttered version of a
task is its name with the ``cluttered-`` prefix. Modules are imported only when a task is made.
"""
from __future__ import annotations

import dataclasses
import importlib

from hclm_jax.env.task import Task

CLUTTERED_PREFIX = "cluttered-"
MODULES = {
    "block-insertion": "hclm_jax.env.tasks.block_insertion",
    "place-red-in-green": "hclm_jax.env.tasks.place_red_in_green",
    "align-box-corner": "hclm_jax.env.tasks.align_box_corner",
    "stack-block-pyramid": "hclm_jax.env.tasks.stack_block_pyramid",
    "block-stacking": "hclm_jax.env.tasks.block_stacking",
    "packing-boxes": "hclm_jax.env.tasks.packing_boxes",
}


def names() -> tuple[str, ...]:
    """All registered task names: the six clean tasks, then their cluttered versions."""
    clean = tuple(MODULES)
    return clean + tuple(CLUTTERED_PREFIX + n for n in clean)


def _split(name: str) -> tuple[str, bool]:
    if not isinstance(name, str) or name not in names():
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(names())}")
    if name.startswith(CLUTTERED_PREFIX):
        return name[len(CLUTTERED_PREFIX):], True
    return name, False


def clean_name(name: str) -> str:
    """The clean task of ``name`` (``cluttered-X`` -> ``X``); ValueError for an unknown task."""
    return _split(name)[0]


def default_config(name: str):
    """A fresh default config of task ``name`` (clean and cluttered share one config type)."""
    base, _ = _split(name)
    return importlib.import_module(MODULES[base]).default_config()


def config_with_clutter(name: str, n_additional: int | None = None):
    """``default_config(name)`` with ``clutter.n_additional`` replaced (if not None): e.g. the
    6..16 grey cubes of the paper's generalization test. Raises ValueError for clean tasks."""
    config = default_config(name)
    if n_additional is None:
        return config
    if not _split(name)[1]:
        raise ValueError(f"n_additional applies to cluttered tasks only, got {name!r}")
    return dataclasses.replace(config, clutter=dataclasses.replace(config.clutter,
                                                                   n_additional=n_additional))


def make(name: str, config=None) -> Task:
    """Build task ``name`` with ``config`` (its module's ``default_config()`` if None)."""
    base, cluttered = _split(name)
    module = importlib.import_module(MODULES[base])
    cfg = module.default_config() if config is None else config
    expected = type(module.default_config())
    if not isinstance(cfg, expected):
        raise TypeError(f"task {name!r} takes a {expected.__name__} config, got {type(cfg).__name__}")
    return module.make_task(cfg, cluttered)
