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

Several hosts (issue 16 item 3): ``maybe_initialize_distributed()`` (first thing of every entry
point) calls ``jax.distributed.initialize`` when ``JAX_COORDINATOR_ADDRESS``,
``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` are set, and does nothing when none is. The mesh
then holds the first K local devices of every process (K as above, the same on every host), in
process order. Every process computes the same global inputs (reset keys from seeds, demos,
initial parameters from the run's key), so ``shard_worlds`` / ``replicate`` take that global host
value and each process places only its own devices' slices of it (no cross-host copy); results
split over the hosts are read back with ``to_host`` (an all-gather). Files are written by
process 0 only (``is_main_process``); orbax checkpoints are saved by every process.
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
# What ``maybe_initialize_distributed`` reads (jax 0.10 reads only the first itself).
DISTRIBUTED_ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def maybe_initialize_distributed() -> bool:
    """``jax.distributed.initialize`` from ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0),
    ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` when they are set; a no-op (False) when none is
    or when JAX is already initialised for several processes. Call it before any other JAX work.
    On CPU the cross-process collectives use gloo (``jax_cpu_collectives_implementation``, set
    here unless set already). Returns True when it initialised. Raises ValueError when only some
    of the variables are set or a count is not an integer."""
    values = {k: os.environ.get(k, "").strip() for k in DISTRIBUTED_ENV}
    given = [k for k, v in values.items() if v]
    if not given:
        return False
    if len(given) < len(DISTRIBUTED_ENV):
        missing = [k for k in DISTRIBUTED_ENV if k not in given]
        raise ValueError(f"{', '.join(given)} set but {', '.join(missing)} not: set all of "
                         f"{', '.join(DISTRIBUTED_ENV)} for a run over several processes, or none")
    try:
        n, pid = int(values["JAX_NUM_PROCESSES"]), int(values["JAX_PROCESS_ID"])
    except ValueError:
        raise ValueError(f"JAX_NUM_PROCESSES={values['JAX_NUM_PROCESSES']!r} and JAX_PROCESS_ID="
                         f"{values['JAX_PROCESS_ID']!r} must be integers") from None
    if not (n >= 1 and 0 <= pid < n):
        raise ValueError(f"JAX_PROCESS_ID={pid} must lie in [0, JAX_NUM_PROCESSES={n})")
    if jax.distributed.is_initialized():
        return False
    if jax.config.jax_cpu_collectives_implementation is None:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(values["JAX_COORDINATOR_ADDRESS"], num_processes=n, process_id=pid)
    return True


def is_main_process() -> bool:
    """True in process 0 (and in a run of one process): the one that writes files."""
    return jax.process_index() == 0


def sync(name: str) -> None:
    """All processes wait here for each other (a no-op with one process); ``name`` must be the
    same string in every process."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def local_mesh_devices() -> int:
    """Devices of this process in the world mesh: ``HCLM_JAX_DEVICES`` if set (1..local
    devices), else all local devices. Raises ValueError for a value that is not a count of local
    devices."""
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


def device_count() -> int:
    """Devices of the world mesh: ``local_mesh_devices()`` times the process count."""
    return local_mesh_devices() * jax.process_count()


@functools.lru_cache(maxsize=8)
def _mesh(n: int, processes: int) -> Mesh:
    devices = [d for p in range(processes)
               for d in sorted((d for d in jax.devices() if d.process_index == p),
                               key=lambda d: d.id)[:n]]
    return Mesh(np.asarray(devices), (WORLDS,))


def world_mesh() -> Mesh:
    """The 1-D mesh ``(WORLDS,)`` over the first ``local_mesh_devices()`` devices of every
    process, in process order (cached)."""
    return _mesh(local_mesh_devices(), jax.process_count())


def check_divisible(n: int, what: str) -> None:
    """ValueError unless the mesh's device count divides ``n`` (``what`` names the setting)."""
    d = device_count()
    if n % d:
        raise ValueError(f"{what} = {n} is not a multiple of the {d} devices the worlds are "
                         f"split over: choose a multiple of {d}, or set {DEVICES_ENV}")


def _place(x: Any, spec: PartitionSpec, mesh: Mesh):
    sharding = NamedSharding(mesh, spec)
    if jax.process_count() == 1 or (isinstance(x, jax.Array) and not x.is_fully_addressable):
        return jax.device_put(x, sharding)
    # Several processes: ``x`` is this process's copy of a global value (the same in every
    # process); device_put places this process's slices of it. Typed PRNG keys travel as their
    # key data (device_put refuses them for devices of other processes).
    if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        data = jax.device_put(np.asarray(jax.random.key_data(x)), sharding)
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    return jax.device_put(np.asarray(x), sharding)


def to_host(tree: Any) -> Any:
    """``jax.device_get`` of ``tree`` (NumPy copies of its arrays), except that arrays split over
    the devices of several processes are all-gathered (every process must call it then)."""
    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
            from jax.experimental import multihost_utils

            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return jax.device_get(x)

    return jax.tree.map(one, tree)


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


def map_worlds(fn):
    """``jax.vmap(fn)`` over the leading world axis of every argument, each device running its
    own worlds alone: a ``jax.shard_map`` of the vmapped ``fn`` over the world mesh when it has
    several devices and their count divides every argument's leading axis, else the vmapped
    ``fn`` itself (one device: the unsharded program; a batch the devices do not divide:
    replicated, as ``shard_worlds`` places it). Call it inside ``jit``.

    Why not leave the split to XLA's SPMD partitioner (``shard_worlds`` alone): in the vmapped
    MJX step the partitioner all-gathers the whole batch before each collision ``top_k`` and
    all-reduces every vmapped ``while`` condition (the solver's iterations, the primitive's
    segments) across the devices, so every device waits for the slowest world of the whole
    batch at every physics step (docs/design-notes.md "Worlds over several devices"). Under
    ``shard_map`` those loops run on each device's worlds alone: no collective at all."""
    batched = jax.vmap(fn)

    def run(*args):
        mesh = world_mesh()
        d = mesh.devices.size
        if d == 1 or any(not x.ndim or x.shape[0] % d for x in jax.tree.leaves(args)):
            return batched(*args)
        spec = PartitionSpec(WORLDS)
        # check_vma off: MJX's loops start from constants that the check would have to see
        # as varying over devices; every output is per world, so none is replicated.
        return jax.shard_map(batched, mesh=mesh, in_specs=tuple(spec for _ in args),
                             out_specs=spec, check_vma=False)(*args)

    return run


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
