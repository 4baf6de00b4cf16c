"""Process-level JAX settings shared by the CLIs and the tests.

``enable_compilation_cache`` turns on JAX's persistent compilation cache (DESIGN section 3: a
second process compiled an MJX scene in 2.5 s instead of 11.3 s). The cache directory defaults to
``~/.cache/hclm_jax/jax`` and can be moved with ``HCLM_JAX_CACHE``; ``HCLM_JAX_CACHE=off``
turns it off (jax 0.10.2's cache writer was seen to crash the interpreter with SIGSEGV while
serializing one XLA:CPU executable, the cluttered-stack-block-pyramid step, in a long test
session).
"""
from __future__ import annotations

import os
from pathlib import Path

import hclm_jax  # noqa: F401  (sets the XLA:CPU deadlock guard before JAX starts)
import jax


def default_cache_dir() -> Path:
    return Path(os.environ.get("HCLM_JAX_CACHE", Path.home() / ".cache" / "hclm_jax" / "jax"))


CACHE_OFF = ("off", "0", "none", "")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Enable JAX's persistent compilation cache at ``path`` (created if missing); None (and
    nothing enabled) if ``path`` is None and ``HCLM_JAX_CACHE`` is ``off``."""
    if path is None and os.environ.get("HCLM_JAX_CACHE", "x").strip().lower() in CACHE_OFF:
        return None
    cache = Path(path) if path is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return cache


def device_description() -> str:
    """Human-readable name of the default device, e.g. 'gpu: NVIDIA H100 80GB HBM3'."""
    d = jax.devices()[0]
    return f"{d.platform}: {getattr(d, 'device_kind', str(d))} (x{jax.device_count()})"
