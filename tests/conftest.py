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


import gc  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_executables():
    """Free every compiled XLA executable once a test module is done.

    Each XLA:CPU executable holds about six memory mappings of its own until JAX's caches drop
    it, and a Linux process may hold at most ``vm.max_map_count`` (65530 by default): one pytest
    process running the whole suite reached that limit around its 177th test, where the next
    XLA compile died with SIGSEGV (clean-clone CI, twice). A module's own fixtures are torn down
    before this one (autouse fixtures are set up first), so nothing it still needs is dropped.
    """
    yield
    jax.clear_caches()
    gc.collect()


MAX_MAPPINGS = 45000  # about 70 % of the default vm.max_map_count (65530)


def _mappings() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


@pytest.fixture(autouse=True)
def _cap_memory_mappings():
    """A safety valve inside big modules: free the compiled executables before a test when the
    process already holds ``MAX_MAPPINGS`` mappings (a worker peaked at 42 723 inside
    tests/test_tasks_b.py with the per-module release alone); the module's fixtures then
    recompile what they still need."""
    if _mappings() > MAX_MAPPINGS:
        jax.clear_caches()
        gc.collect()
    yield
