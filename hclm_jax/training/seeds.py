"""Disjoint episode seeds for training, validation and testing (DESIGN section 8).

Ravens draws training episodes from even seeds and test episodes from odd seeds; we keep that and
put validation on a disjoint odd range far above the test range:

- train:      ``2 i``                for i = 0, 1, 2, ...                (even)
- test:       ``2 i + 1``            for i in [0, TEST_CAPACITY)        (odd, below 1_000_001)
- validation: ``1_000_001 + 2 i``    for i in [0, VALIDATION_CAPACITY)  (odd, from 1_000_001)

The three sets never share a seed (``split_of`` tells which set a seed belongs to). Seeds are
int64 numbers; every seed must fit JAX's default int32 (``MAX_SEED``), because an episode's key is
``jax.random.PRNGKey(seed)`` (``keys``), which is what ``Env.reset`` is given (through
``hclm_jax.training.rollout.episode_keys``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

VALIDATION_OFFSET = 1_000_001
MAX_SEED = 2**31 - 1
TEST_CAPACITY = VALIDATION_OFFSET // 2  # test seeds 1, 3, ..., 999_999
VALIDATION_CAPACITY = (MAX_SEED - VALIDATION_OFFSET) // 2 + 1
TRAIN_CAPACITY = MAX_SEED // 2 + 1


def _indices(n: int, start: int, capacity: int, split: str) -> np.ndarray:
    n, start = int(n), int(start)
    if n < 0 or start < 0:
        raise ValueError(f"{split} seeds: n and start must be >= 0, got n={n}, start={start}")
    if start + n > capacity:
        raise ValueError(
            f"{split} seeds: indices [{start}, {start + n}) exceed the {capacity} {split} seeds "
            "that stay disjoint from the other sets"
        )
    return np.arange(start, start + n, dtype=np.int64)


def train_seeds(n: int, start: int = 0) -> np.ndarray:
    """int64 [n]: the even train seeds ``2 i`` for i in [start, start + n)."""
    return 2 * _indices(n, start, TRAIN_CAPACITY, "train")


def test_seeds(n: int, start: int = 0) -> np.ndarray:
    """int64 [n]: the odd test seeds ``2 i + 1`` for i in [start, start + n)."""
    return 2 * _indices(n, start, TEST_CAPACITY, "test") + 1


def validation_seeds(n: int, start: int = 0) -> np.ndarray:
    """int64 [n]: the validation seeds ``1_000_001 + 2 i`` for i in [start, start + n)."""
    return VALIDATION_OFFSET + 2 * _indices(n, start, VALIDATION_CAPACITY, "validation")


def split_of(seed: int) -> str:
    """Which set a seed belongs to: 'train', 'test' or 'validation'."""
    seed = int(seed)
    if not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed {seed} is outside [0, {MAX_SEED}]")
    if seed % 2 == 0:
        return "train"
    return "test" if seed < VALIDATION_OFFSET else "validation"


def keys(seeds) -> jax.Array:
    """PRNG keys [n, 2] (uint32): ``jax.random.PRNGKey(seed)`` per seed, vmapped."""
    s = np.asarray(seeds, dtype=np.int64).reshape(-1)
    if s.size and (s.min() < 0 or s.max() > MAX_SEED):
        raise ValueError(f"seeds must lie in [0, {MAX_SEED}], got [{s.min()}, {s.max()}]")
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(s, jnp.int32))
