"""Test session settings: deadlock guard and compilation cache before any test touches JAX."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")

import hclm_jax  # noqa: E402,F401  (XLA:CPU deadlock guard)
from hclm_jax import runtime  # noqa: E402

runtime.enable_compilation_cache()
