"""Dotted ``KEY=VALUE`` overrides of the typed, frozen config dataclasses (``--set`` of every CLI).

    apply(config, ["train.hrl.learning_rate=1e-4", "train.hrl.replay.batch_size=8"])

returns a new config with those fields replaced, nested dataclasses rebuilt from the inside out,
so each one's ``__post_init__`` checks run on the new values. A value is parsed by the field's
annotated type: ``int``, ``float``, ``bool`` (true/false/1/0), ``str``, ``Literal[...]``,
``X | None`` ("none" gives None), tuples (``1,2,3`` or ``(1, 2, 3)``). An unknown field, a
section given a value, or a value of the wrong type raises ``OverrideError`` naming the key,
the expected type and, for an unknown field, the valid ones.

The config may also be a mapping of root names to config dataclasses, for a command that builds
several (``experiments.evaluate``: ``{"task": ..., "env": EnvConfig(), "scene": SceneConfig()}``):

    apply(roots, ["task.clutter.n_additional=8", "env.push_reward_weight=0.5"])

returns a new dict; the first part of each key names the root.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import types
import typing
from typing import Any, Mapping, Sequence


class OverrideError(ValueError):
    """A ``--set`` override that names no field or carries a value the field cannot take."""


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _fields(config) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(config) if f.init}


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _parse(text: str, tp, key: str):
    """``text`` as a value of annotated type ``tp`` (raises OverrideError)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and text.strip().lower() in ("none", "null"):
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _parse(text, arg, key)
            except OverrideError:
                pass
        raise OverrideError(f"{key}: {text!r} is not a {_type_name(tp)}")
    if origin is typing.Literal:
        for choice in args:
            if str(choice) == text.strip():
                return choice
        raise OverrideError(f"{key}: {text!r} is not one of {', '.join(map(str, args))}")
    if tp is bool:
        low = text.strip().lower()
        if low in ("true", "1", "yes"):
            return True
        if low in ("false", "0", "no"):
            return False
        raise OverrideError(f"{key}: {text!r} is not a bool (true or false)")
    if tp is int:
        try:
            return int(text.strip().replace("_", ""))
        except ValueError:
            raise OverrideError(f"{key}: {text!r} is not an int") from None
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise OverrideError(f"{key}: {text!r} is not a float") from None
    if tp is str:
        return text
    if origin is tuple:
        raw = text.strip()
        if raw.startswith("(") and raw.endswith(")"):
            raw = raw[1:-1]
        items = [t for t in (s.strip() for s in raw.split(",")) if t]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse(t, args[0], key) for t in items)
        if args and len(items) != len(args):
            raise OverrideError(f"{key}: {text!r} needs {len(args)} comma-separated values")
        return tuple(_parse(t, a, key) for t, a in zip(items, args)) if args else tuple(
            ast.literal_eval(t) for t in items)
    if dataclasses.is_dataclass(tp):
        names = ", ".join(f"{key}.{n}" for n in _fields(tp))
        raise OverrideError(f"{key} is a config section, not a value; set one of its fields: {names}")
    raise OverrideError(f"{key}: fields of type {_type_name(tp)} cannot be set from the command line")


def _replace(config, path: list[str], text: str, key: str):
    fields = _fields(config)
    name = path[0]
    if name not in fields:
        prefix = key[: len(key) - len(".".join(path))]
        valid = ", ".join(prefix + n for n in fields)
        raise OverrideError(f"unknown config field {key!r} ({type(config).__name__} has: {valid})")
    current = getattr(config, name)
    tp = _hints(type(config))[name]
    if len(path) == 1:
        if dataclasses.is_dataclass(current):
            _parse(text, type(current), key)  # raises: a section, not a value
        value = _parse(text, tp, key)
    else:
        if not dataclasses.is_dataclass(current):
            raise OverrideError(f"{key}: {'.'.join(path[:1])} is a value, not a config section")
        value = _replace(current, path[1:], text, key)
    try:
        return dataclasses.replace(config, **{name: value})
    except (TypeError, ValueError) as e:
        raise OverrideError(f"{key}={text}: {e}") from None


def split(setting: str) -> tuple[str, str]:
    """``"a.b=1"`` -> ``("a.b", "1")``; raises OverrideError if there is no ``=`` or no key."""
    key, sep, value = setting.partition("=")
    if not sep or not key.strip():
        raise OverrideError(f"--set {setting!r}: write KEY=VALUE, e.g. train.hrl.learning_rate=1e-4")
    return key.strip(), value.strip()


def _replace_root(roots: dict, key: str, text: str) -> None:
    root, _, rest = key.partition(".")
    if root not in roots:
        valid = ", ".join(f"{r}.*" for r in roots)
        raise OverrideError(f"unknown config root {root!r} in {key!r} (roots: {valid})")
    if not rest:
        _parse(text, type(roots[root]), key)  # raises: a section, not a value
    roots[root] = _replace(roots[root], rest.split("."), text, key)


def apply(config, settings: Sequence[str]):
    """``config`` with each ``KEY=VALUE`` of ``settings`` applied in order (see module doc).

    Args:
      config: a config dataclass, or a mapping of root names to config dataclasses (keys then
        start with a root name).
      settings: ``KEY=VALUE`` strings; later ones win.
    Returns:
      the new config (a new dict for a mapping; the input is unchanged).
    Raises:
      OverrideError: an unknown key or root, a section given a value, or a bad value.
    """
    if isinstance(config, Mapping):
        roots = dict(config)
        for setting in settings:
            _replace_root(roots, *split(setting))
        return roots
    for setting in settings:
        key, text = split(setting)
        config = _replace(config, key.split("."), text, key)
    return config


def field_paths(config, prefix: str = "") -> list[str]:
    """Every settable dotted key of ``config`` (a config dataclass or a mapping of root names
    to them; for help texts and error messages)."""
    if isinstance(config, Mapping):
        return [k for root, value in config.items() for k in field_paths(value, f"{prefix}{root}.")]
    out = []
    for name in _fields(config):
        value = getattr(config, name)
        if dataclasses.is_dataclass(value):
            out += field_paths(value, f"{prefix}{name}.")
        else:
            out.append(prefix + name)
    return out
