"""Data parallelism for the learner: the environments split over a 1-D mesh of devices, one
global batch.

The environment axis of everything that has one (env states, episode counters, the reward
normaliser's per-env returns, rollouts) is sharded over the mesh axis `AXIS`; parameters,
optimiser and statistics are replicated. Env steps run under `jax.shard_map`, so each device
steps only its own environments (custom kernels such as Warp's stay local); everything else is
the single-device program, partitioned by XLA: the policy's forward passes, GAE, the shuffled
minibatches of the global batch and the gradients' mean over it (an all-reduce across devices).
With JAX's partitionable threefry (on by default) random draws do not depend on the sharding,
so N devices compute the same update as one, up to the order of floating-point reductions.

Multi-host: after `jax.distributed.initialize()` in every process, `device_mesh()` spans the
devices of all processes (README, "Training on many devices").
"""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["AXIS", "check_envs", "device_mesh", "per_env", "replicated", "sharded_envs"]

AXIS = "envs"
"""Name of the mesh axis the environments are split over."""


def device_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `num_devices` of `jax.devices()` (every process's devices after
    `jax.distributed.initialize`; None: all of them). ValueError if there are fewer."""
    devices = jax.devices()
    count = len(devices) if num_devices is None else num_devices
    if not 1 <= count <= len(devices):
        raise ValueError(
            f"devices must be in [1, {len(devices)}] (the {devices[0].platform} devices "
            f"visible), got {count}"
        )
    return Mesh(devices[:count], (AXIS,))


def check_envs(num_envs: int, mesh: Mesh) -> None:
    """ValueError unless `num_envs` environments split evenly over the mesh's devices."""
    if num_envs % mesh.size:
        raise ValueError(
            f"ppo.num_envs ({num_envs}) must be divisible by the number of devices ({mesh.size})"
        )


def sharded_envs(mesh: Mesh) -> NamedSharding:
    """Arrays whose leading axis is the environments, split over the mesh."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Arrays held whole on every device of the mesh."""
    return NamedSharding(mesh, PartitionSpec())


def per_env(fn: Callable, mesh: Mesh | None) -> Callable:
    """`jax.vmap(fn)` over a leading environment axis of every argument and output; with a
    mesh, each device maps its own block of environments (`jax.shard_map`; values `fn` closes
    over are replicated). The number of environments must divide by the mesh size."""
    batched = jax.vmap(fn)
    if mesh is None:
        return batched
    spec = PartitionSpec(AXIS)
    # check_vma off: custom calls (Warp kernels) have no replication rule to check.
    return jax.shard_map(batched, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
