"""Runs (seeds and/or sweep points) spread over several devices and hosts with JAX's own SPMD machinery: a 1-D
mesh named ``"runs"``, every leaf's leading (run) axis split over it, and the same jitted, vmapped program that
runs on one device, which XLA then partitions (GSPMD). Runs are independent, so each device holds and steps whole
runs and no run's data moves between devices; the devices only agree, once per iteration of the rollout's and
TD3's loops, on whether every run is done (an all-reduce of one boolean).

Several hosts: call ``jax.distributed.initialize(...)`` first, in every process; ``jax.devices()`` then spans all
hosts and ``run_mesh()`` uses them all (see ``experiments/multihost.py``)."""
from __future__ import annotations

from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

AXIS = "runs"


def run_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A mesh with one axis, ``"runs"``, over ``devices`` (default: every device of every process)."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("run_mesh needs at least one device")
    # Auto axes: XLA propagates the runs' sharding through the unannotated program (GSPMD). Spelled out because
    # newer JAX makes Explicit, sharding-in-types axes the default of jax.make_mesh.
    return Mesh(np.asarray(devices, dtype=object), (AXIS,), axis_types=(AxisType.Auto,))


def devices_for_runs(n_runs: int, available: int) -> int:
    """The default device count: as many devices as split ``n_runs`` evenly, at most all of them (1 seed on 8
    GPUs uses one; 6 seeds on 8 use 6; 16 use 8)."""
    return max(k for k in range(1, available + 1) if n_runs % k == 0)


def mesh_for(devices: int | None = None, n_runs: int | None = None) -> Mesh:
    """The mesh ``train(..., devices=...)`` uses: K the first K of ``jax.devices()``; None as many as split
    ``n_runs`` evenly (every device when ``n_runs`` is not given)."""
    available = jax.devices()
    if devices is None:
        k = len(available) if n_runs is None else devices_for_runs(n_runs, len(available))
        return run_mesh(available[:k])
    if isinstance(devices, bool) or not isinstance(devices, (int, np.integer)) or not 1 <= devices <= len(available):
        raise ValueError(f"devices = {devices!r} is not allowed: devices must be an int from 1 to the "
                         f"{len(available)} device(s) JAX sees ({available[0].platform})")
    return run_mesh(available[:int(devices)])


def check_divisible(n_runs: int, mesh: Mesh) -> None:
    """Refuse, rather than pad with dummy runs, a run count that does not split evenly over the mesh: padding
    would spend devices on runs nobody asked for and change what a seed list means."""
    n = mesh.devices.size
    if n_runs % n:
        fits = ", ".join(str(k) for k in range(1, n + 1) if n_runs % k == 0)
        runs = f"{n_runs} run" + ("s" if n_runs != 1 else "")
        raise ValueError(f"{runs} cannot be split evenly over {n} devices: use a multiple of {n} seeds or --devices K "
                         f"(devices=K from Python) with K dividing {n_runs} ({fits}); jerl does not pad with "
                         f"dummy runs")


def _spec(ndim: int) -> PartitionSpec:
    return PartitionSpec(AXIS) if ndim >= 1 else PartitionSpec()


def run_shardings(tree: Any, mesh: Mesh) -> Any:
    """The sharding of every leaf of ``tree`` (arrays or ``ShapeDtypeStruct``s): leading axis over ``"runs"``,
    leaves with no axis replicated."""
    return jax.tree.map(lambda x: NamedSharding(mesh, _spec(x.ndim if hasattr(x, "ndim") else np.ndim(x))), tree)


def abstract_runs(tree: Any, mesh: Mesh) -> Any:
    """``ShapeDtypeStruct``s that carry the run sharding, as a restore target: orbax then reads each device's
    slice straight onto that device (and reshards a checkpoint saved on another device count)."""
    return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s),
                        tree, run_shardings(tree, mesh))


def shard_runs(tree: Any, mesh: Mesh) -> Any:
    """Every leaf with its leading (run) axis split over the mesh (leaves with no axis replicated).

    On several hosts every process must pass the same values (JAX checks); an array on this process's devices
    alone goes through the host, because ``device_put`` to a sharding that spans other hosts accepts only host
    values or arrays that are already global."""
    multihost = jax.process_count() > 1

    def place(x, sharding):
        if multihost and isinstance(x, jax.Array) and x.is_fully_addressable:
            x = np.asarray(x)
        return jax.device_put(x, sharding)
    return jax.tree.map(place, tree, run_shardings(tree, mesh))


def to_host(tree: Any) -> Any:
    """numpy copies of every leaf, whole (every run), in every process: ``jax.device_get`` cannot read the shards
    that other hosts hold, so arrays that span hosts are all-gathered first."""
    if all(not isinstance(x, jax.Array) or x.is_fully_addressable for x in jax.tree.leaves(tree)):
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))
    return jax.tree.map(get, tree)
