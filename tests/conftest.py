"""Test session settings: deadlock guard and compilation cache before any test touches JAX."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")

import hclm_jax  # noqa: E402,F401  (XLA:CPU deadlock guard)
from hclm_jax import runtime  # noqa: E402

# The persistent compilation cache is opt-in for the tests (HCLM_TEST_CACHE=1): in a clean-clone
# CI run, jax 0.10.2's cache writer crashed the interpreter (SIGSEGV in XLA:CPU executable
# serialization) at the same test twice; the in-memory jit caches serve one session anyway.
# CLIs called by tests enable it too unless HCLM_JAX_CACHE says off, so say off.
if os.environ.get("HCLM_TEST_CACHE") == "1":
    runtime.enable_compilation_cache()
else:
    os.environ["HCLM_JAX_CACHE"] = "off"
