"""One compiled ``module.init`` per network, shared by every initialisation of it.

``jax.jit(module.init)`` builds a new jitted function from a new bound method at each call, so
jit's cache never hits: every seed, resume or untrained baseline of a run compiled the whole
initialiser again (about 60 s per Transporter net on the 2-core CPU, one threefry sampler per
parameter). Linen modules hash and compare by their fields (a module's config), so equal
modules share one entry here and a new key reuses the compiled program.
"""
from __future__ import annotations

import functools
from typing import Callable

import flax.linen as nn
import jax


@functools.lru_cache(maxsize=32)
def _jitted(module: nn.Module) -> Callable:
    return jax.jit(module.init)


def jitted_init(module: nn.Module) -> Callable:
    """``jax.jit(module.init)``, compiled once per distinct module (per input shapes and dtypes,
    as jit does). A module that cannot be hashed gets a fresh, uncached jit."""
    try:
        return _jitted(module)
    except TypeError:  # unhashable field values
        return jax.jit(module.init)
