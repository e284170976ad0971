"""Data parallelism over the local devices: shard a batch (of envs, designs, runs) by its
leading axis.

The models and environments are pure functions batched by ``jax.vmap``; spreading the batch over
several GPUs needs no change to them. Put the batched state on a one-axis device mesh with
:func:`shard_batch`, and ``jax.jit`` partitions the vmapped program along that axis (GSPMD):
each device steps its slice of the envs, and nothing crosses devices unless the program reduces
over the batch. The optimiser sweeps use :func:`jax.shard_map` instead (``diffcell/jobs/sweep_runs.py``),
because each GA run there is an independent ``while_loop`` whose trip count differs per run.

Example (four CPU "devices" stand in for GPUs)::

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -c '
    import jax
    from diffcell.envs.drilling import DrillingEnv
    from diffcell.parallel import batch_mesh, shard_batch
    env = DrillingEnv()
    mesh = batch_mesh(4)
    keys = shard_batch(jax.random.split(jax.random.PRNGKey(0), 1024), mesh)
    states = jax.jit(jax.vmap(env.reset))(keys)   # 256 envs per device
    print(states.obs.sharding)'
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def batch_mesh(n_devices: int | None = None, devices=None) -> Mesh:
    """A one-axis mesh (axis name ``"batch"``) over the first ``n_devices`` local devices.

    Args:
      n_devices: how many devices (default: all local devices of the default backend).
      devices: an explicit device list instead (overrides ``n_devices``).

    Raises:
      ValueError: ``n_devices`` below 1 or above the number of local devices.
    """
    if devices is None:
        local = jax.local_devices()
        n = len(local) if n_devices is None else int(n_devices)
        if not 1 <= n <= len(local):
            raise ValueError(f"n_devices={n_devices} but {len(local)} local device(s) are present "
                             f"({local[0].platform}); on a CPU, XLA_FLAGS="
                             f"--xla_force_host_platform_device_count=N makes N")
        devices = local[:n]
    return Mesh(np.asarray(devices), (BATCH_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """The sharding that splits an array's leading axis over ``mesh``'s batch axis."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXIS))


def shard_batch(tree: Any, mesh: Mesh) -> Any:
    """Place every array leaf of ``tree`` with its leading (batch) axis split over ``mesh``.

    Args:
      tree: a pytree of arrays sharing a leading batch axis of size B (env states, designs, keys
        — typed PRNG keys and raw uint32 keys alike).
      mesh: from :func:`batch_mesh`.

    Returns:
      The same tree, each leaf a global array of shape (B, ...) with B/n rows on each device.

    Raises:
      ValueError: a leaf without a leading axis, or B not divisible by the device count (pad
        the batch, or choose a batch that is a multiple of the device count).
    """
    n = mesh.devices.size
    sharding = batch_sharding(mesh)

    def put(leaf):
        shape = np.shape(leaf)
        if len(shape) == 0:
            raise ValueError("shard_batch: a leaf has no batch axis (a scalar); batch it first")
        if shape[0] % n:
            raise ValueError(f"shard_batch: batch size {shape[0]} is not a multiple of the "
                             f"{n} devices; pad it to {-(-shape[0] // n) * n}")
        return jax.device_put(leaf, sharding)

    return jax.tree_util.tree_map(put, tree)
