"""hclm-jax: HCLM on a batched MuJoCo-MJX ClutteredRavens.

Importing this package guards against the XLA:CPU deadlock of batched MJX (DESIGN section 3):
if JAX has not started yet, ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` is
appended to ``XLA_FLAGS``. If JAX was imported first without the flag, a warning says how to fix
it. The flag has no measured cost, and it only affects the CPU backend.
"""
import os
import sys
import warnings

CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def _guard_xla_cpu_deadlock() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return
    if "jax" in sys.modules:
        try:
            started = bool(sys.modules["jax"]._src.xla_bridge._backends)
        except AttributeError:
            started = True
        if started:
            warnings.warn(
                "JAX started before hclm_jax was imported, without "
                f"XLA_FLAGS={CPU_SCHEDULER_FLAG}; batched MJX on CPU may hang. "
                "Import hclm_jax first or set that flag in the environment.",
                RuntimeWarning,
                stacklevel=3,
            )
            return
    os.environ["XLA_FLAGS"] = (flags + " " + CPU_SCHEDULER_FLAG).strip()


_guard_xla_cpu_deadlock()

__version__ = "0.1.0"
