"""Batched worlds split over the local devices (issue 16 item 1): one code path for 1 and N devices.

Every batched program of the project (``BatchedEnv``'s reset and step, the rollout loops, the
policies) is ``jit(vmap(...))`` over a leading world axis. Here that axis is laid out over a
1-D ``jax.sharding.Mesh`` of the local devices (axis ``WORLDS``): ``shard_worlds`` places the
reset keys of a batch with ``NamedSharding(mesh, P(WORLDS))``, and XLA's SPMD partitioner
propagates that layout through every program that consumes the states, so each device steps its
own worlds; network parameters are ``replicate``-d (one copy per device). With one device the
mesh has one entry and the programs are those of an unsharded run.

A batch whose size the device count does not divide is replicated instead (each device runs
every world; results unchanged, no speed-up): ``shard_worlds`` never pads, so a run's batches,
seeds and results do not depend on how many devices there are. Choose ``num_envs`` / batch sizes
that the device count divides (``check_divisible`` says so in one line).

``HCLM_JAX_DEVICES=K`` (environment) limits the mesh to the first K local devices (1: one device
even where there are more); unset: all local devices.
"""
from __future__ import annotations

import functools
import os
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

WORLDS = "worlds"  # the mesh axis of the batched worlds
DEVICES_ENV = "HCLM_JAX_DEVICES"


def device_count() -> int:
    """Devices of the world mesh: ``HCLM_JAX_DEVICES`` if set (1..local devices), else all local
    devices. Raises ValueError for a value that is not a count of local devices."""
    n_local = jax.local_device_count()
    raw = os.environ.get(DEVICES_ENV, "").strip()
    if not raw:
        return n_local
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if not 1 <= n <= n_local:
        raise ValueError(f"{DEVICES_ENV}={raw!r}: give a device count from 1 to {n_local} "
                         "(the local devices), or unset it to use all of them")
    return n


@functools.lru_cache(maxsize=8)
def _mesh(n: int) -> Mesh:
    return Mesh(np.asarray(jax.local_devices()[:n]), (WORLDS,))


def world_mesh() -> Mesh:
    """The 1-D mesh ``(WORLDS,)`` over ``device_count()`` local devices (cached)."""
    return _mesh(device_count())


def check_divisible(n: int, what: str) -> None:
    """ValueError unless the mesh's device count divides ``n`` (``what`` names the setting)."""
    d = device_count()
    if n % d:
        raise ValueError(f"{what} = {n} is not a multiple of the {d} devices the worlds are "
                         f"split over: choose a multiple of {d}, or set {DEVICES_ENV}")


def _place(x: Any, spec: PartitionSpec, mesh: Mesh):
    return jax.device_put(x, NamedSharding(mesh, spec))


def shard_worlds(tree: Any) -> Any:
    """``tree`` (arrays with a leading world axis [B, ...]) split over the world mesh along B;
    replicated where the device count does not divide B (module docstring). One device: the
    arrays placed on it, values unchanged."""
    mesh = world_mesh()
    d = mesh.devices.size

    def one(x):
        x = jax.numpy.asarray(x)
        spec = PartitionSpec(WORLDS) if x.ndim and x.shape[0] % d == 0 else PartitionSpec()
        return _place(x, spec, mesh)

    return jax.tree.map(one, tree)


def replicate(tree: Any) -> Any:
    """Every array of ``tree`` with one copy per device of the world mesh (parameters, optimizer
    and replay states): what programs over sharded worlds take beside them."""
    mesh = world_mesh()
    return jax.tree.map(lambda x: _place(jax.numpy.asarray(x), PartitionSpec(), mesh), tree)


def constrain_worlds(tree: Any) -> Any:
    """Inside a jitted program: ``tree``'s arrays (leading batch axis) laid out over the world
    mesh along that axis where the device count divides it (a ``with_sharding_constraint``), so
    the per-sample work of an update (forward, backward) is split over the devices and XLA sums
    the gradients across them. Unchanged values; a no-op layout on one device."""
    mesh = world_mesh()
    d = mesh.devices.size

    def one(x):
        if d == 1 or not x.ndim or x.shape[0] % d:
            return x
        return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, PartitionSpec(WORLDS)))

    return jax.tree.map(one, tree)
