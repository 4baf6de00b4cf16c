"""Preset names shared by BC (``bc_train.preset_config``) and HCLM (``hrl_train.preset_config``),
and the scale label a result carries (results.json ``scale``, ``experiments.report``).

- ``small``: a smoke run of the whole pipeline on a CPU in minutes; learns nothing (scale
  ``smoke``).
- ``cpu``: a real run on a 2-core CPU, same network structure as the paper at half the
  resolution and width 16 (scale ``cpu``; docs/design-notes.md "cpu preset").
- ``default``: the paper's sizes, for one GPU (scale ``paper``).

Settings changed by hand keep their preset's name; a config built without a preset is
``custom`` (scale ``custom``). CPU-scale and smoke results are never reported beside the paper's
numbers.
"""
from __future__ import annotations

PRESETS = ("small", "cpu", "default")
_SCALES = {"small": "smoke", "cpu": "cpu", "default": "paper"}


def scale_of(preset: str) -> str:
    """``paper``, ``cpu``, ``smoke`` or ``custom`` (an unknown preset name)."""
    return _SCALES.get(preset, "custom")
