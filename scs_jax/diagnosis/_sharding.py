"""Trials across devices: shard the leading (trial) axis with `jax.sharding`.

Every kernel is a vmap over trials with no cross-trial reduction, so placing inputs
with a `NamedSharding` over a 1-D mesh is all it takes: XLA partitions the jitted
computation and each device diagnoses its own slice; results equal a one-device run.

Multi-host: call `jax.distributed.initialize()` on every process first (coordinator
address, process count and id, or the cluster's auto-detection), then pass
`jax.devices()` (all hosts' devices) here; each process feeds its own trials with
`jax.make_array_from_process_local_data(trial_sharding(), local_readings)`.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["shard_trials", "trial_sharding"]


def trial_sharding(devices: Sequence[jax.Device] | None = None) -> NamedSharding:
    """Sharding of the leading axis over `devices` (default: all local devices)."""
    devices = list(jax.local_devices() if devices is None else devices)
    return NamedSharding(Mesh(devices, ("trials",)), PartitionSpec("trials"))


def shard_trials(tree, devices: Sequence[jax.Device] | None = None):
    """Place every array of `tree` with its leading axis split across devices.

    The leading axis must be divisible by the number of devices.
    """
    sharding = trial_sharding(devices)
    n = sharding.mesh.size

    def put(x):
        if x.shape[0] % n:
            raise ValueError(
                f"The trial axis ({x.shape[0]}) must be divisible by the {n} devices; "
                "pad the batch (e.g. repeat its last trial) or choose the chunk size."
            )
        return jax.device_put(x, sharding)

    return jax.tree.map(put, tree)
