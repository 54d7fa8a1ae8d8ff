"""Several devices: sweep members spread over a device mesh, and multi-host start-up.

What is distributed. A run trains a list of members (sweep configurations x seeds, ``mjx_irl.run``) as one
stacked ``TrainState`` with a leading member axis, stepped by ``vmap(train_step)``. With several devices the
member axis is sharded over a one-axis ``jax.sharding.Mesh`` (axis ``MEMBER_AXIS``): device d holds members
``d * C / D .. (d + 1) * C / D - 1`` of a chunk of C members (D devices), and the vmapped step is jitted with that
sharding for its input and output state, so each member's parameters, optimiser states and buffers stay on its
device and the step needs no communication between devices (members are independent); only the per-member
metrics, (C,) each, are gathered (replicated on every device, so that every host can read them).
C must be a multiple of D: ``chunk_size_for_devices`` rounds a chunk up, and ``mjx_irl.run`` fills the extra
slots with copies of the last member, whose results it drops.

A single run (one member) instead splits its env batch: the rollout constrains its env states to
``env_batch_sharding`` (a one-axis mesh, axis ``ENV_AXIS``), so device d simulates envs
``d * N / D .. (d + 1) * N / D - 1`` of the N (the sampled plus the mean-action evaluation episodes: a
multiple of D). Parameters, optimiser
states and buffers are replicated (``jit_env_parallel_step``); XLA's sharding propagation partitions the
work that follows the rollout and inserts the all-reduces of its sums (policy gradient, Fisher-vector
products, value and discriminator losses, normaliser statistics) itself. Results differ from one device only
by the order of those float32 sums.

Several hosts. ``maybe_initialize_distributed`` starts ``jax.distributed`` when the launcher says so
(``mjx_irl.run`` calls it first thing). The mesh is over the LOCAL devices of each process
(``jax.local_devices()``): every process trains the members its own command line names and writes its own run
directory; one mesh spanning the hosts (global arrays, metrics and checkpoints gathered across processes) is
not done. Untested beyond the no-op without a launcher: this machine has one host and no GPU.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

MEMBER_AXIS = "members"
ENV_AXIS = "envs"
# Environment variables that describe a multi-process launch explicitly (jax itself reads only the first).
COORDINATOR_ENV = "JAX_COORDINATOR_ADDRESS"
NUM_PROCESSES_ENV = "JAX_NUM_PROCESSES"
PROCESS_ID_ENV = "JAX_PROCESS_ID"


def maybe_initialize_distributed(
    environ: Mapping[str, str] | None = None,
    initialize: Callable[..., None] | None = None,
) -> bool:
    """Calls ``jax.distributed.initialize`` if this process is one of several of a launch, else nothing.

    A launch of several processes is recognised by
      * ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0) with ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``
        (passed explicitly), or
      * a SLURM step of more than one task (``SLURM_NTASKS`` > 1 with ``SLURM_STEP_NODELIST``) or an Open MPI
        job of more than one rank (``OMPI_COMM_WORLD_SIZE`` > 1), left to jax's cluster auto-detection.
    Must run before anything touches a device (the first ``jax.devices()`` fixes the backend).

    Args:
      environ: the environment to read (default ``os.environ``).
      initialize: the initialiser (default ``jax.distributed.initialize``; a parameter for tests).

    Returns:
      whether it initialised.
    """
    environ = os.environ if environ is None else environ
    initialize = jax.distributed.initialize if initialize is None else initialize
    if COORDINATOR_ENV in environ:
        missing = [name for name in (NUM_PROCESSES_ENV, PROCESS_ID_ENV) if name not in environ]
        if missing:
            raise ValueError(f"{COORDINATOR_ENV} is set but {', '.join(missing)} is not")
        initialize(coordinator_address=environ[COORDINATOR_ENV], num_processes=int(environ[NUM_PROCESSES_ENV]),
                   process_id=int(environ[PROCESS_ID_ENV]))
        return True
    slurm = int(environ.get("SLURM_NTASKS", "1")) > 1 and "SLURM_STEP_NODELIST" in environ
    mpi = int(environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1
    if slurm or mpi:
        initialize()
        return True
    return False


def resolve_device_count(requested: int | str | None) -> int:
    """Devices to use: ``"auto"`` = all of ``jax.local_devices()``, None = 1, else the number (at most all)."""
    available = jax.local_device_count()
    if requested is None:
        return 1
    if requested == "auto":
        return available
    count = int(requested)
    if not 1 <= count <= available:
        raise ValueError(f"asked for {count} devices; {available} available ({jax.default_backend()})")
    return count


def chunk_size_for_devices(chunk_size: int, num_devices: int) -> int:
    """The smallest multiple of ``num_devices`` that holds ``chunk_size`` members: D ceil(C / D)."""
    return num_devices * math.ceil(chunk_size / num_devices)


def devices_for_chunk(chunk_size: int, num_devices: int) -> int:
    """The most devices, at most ``num_devices``, over which a chunk of ``chunk_size`` members splits evenly."""
    return max(d for d in range(1, min(num_devices, chunk_size) + 1) if chunk_size % d == 0)


def _one_axis_mesh(axis: str, num_devices: int | None, devices: Sequence[jax.Device] | None) -> Mesh:
    devices = list(jax.local_devices() if devices is None else devices)
    num_devices = len(devices) if num_devices is None else num_devices
    if not 1 <= num_devices <= len(devices):
        raise ValueError(f"asked for {num_devices} devices of {len(devices)}")
    return Mesh(devices[:num_devices], (axis,))


def member_mesh(num_devices: int | None = None, devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh (``MEMBER_AXIS``) over the first ``num_devices`` of ``devices`` (default: this process's)."""
    return _one_axis_mesh(MEMBER_AXIS, num_devices, devices)


def member_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (member) axis split over the mesh; every other axis whole on each device."""
    return NamedSharding(mesh, PartitionSpec(MEMBER_AXIS))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """A whole copy on every device of the mesh."""
    return NamedSharding(mesh, PartitionSpec())


def shard_members(tree: Any, mesh: Mesh) -> Any:
    """Places every leaf of a stacked pytree (leading axis = members, a multiple of the mesh size) with
    ``member_sharding``."""
    size = mesh.devices.size
    for leaf in jax.tree.leaves(tree):
        if leaf.shape[:1] == () or leaf.shape[0] % size:
            raise ValueError(f"a leaf of shape {leaf.shape} has no leading member axis divisible by {size} devices")
    return jax.device_put(tree, member_sharding(mesh))


def jit_member_step(
    step_chunk: Callable[[Any], tuple[Any, Mapping[str, jax.Array]]],
    mesh: Mesh,
    donate_argnums: tuple[int, ...] = (),
) -> Callable[[Any], tuple[Any, Mapping[str, jax.Array]]]:
    """``jax.jit(step_chunk)`` with the stacked state sharded by member in and out and the metrics replicated.

    ``step_chunk``: stacked TrainState (C, ...) -> (stacked TrainState (C, ...), metrics {name: (C,)}), e.g.
    ``run.Trainer.step_chunk``. Each member's computation is local to its device (vmap over independent
    members), so XLA inserts no communication except the all-gather of the (C,) metrics.
    """
    by_member = member_sharding(mesh)
    return jax.jit(step_chunk, in_shardings=(by_member,), out_shardings=(by_member, replicated_sharding(mesh)),
                   donate_argnums=donate_argnums)


def env_mesh(num_devices: int | None = None, devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh (``ENV_AXIS``) over the first ``num_devices`` of ``devices`` (default: this process's)."""
    return _one_axis_mesh(ENV_AXIS, num_devices, devices)


def splits_envs(mesh: Mesh) -> bool:
    """Whether ``mesh`` is an ``env_mesh`` (a single run's env batch split), not a ``member_mesh``."""
    return mesh.axis_names == (ENV_AXIS,)


def env_batch_sharding(mesh: Mesh) -> NamedSharding:
    """The env-batch axis (leading axis of every env-state leaf) split over an ``env_mesh``."""
    return NamedSharding(mesh, PartitionSpec(ENV_AXIS))


def jit_env_parallel_step(
    step: Callable[[Any], tuple[Any, Mapping[str, jax.Array]]],
    mesh: Mesh,
    donate_argnums: tuple[int, ...] = (),
) -> Callable[[Any], tuple[Any, Mapping[str, jax.Array]]]:
    """``jax.jit(step)`` with the state and the metrics replicated over ``mesh``, for a ``step`` whose rollout
    splits its env batch by ``env_batch_sharding(mesh)`` (``train.make_train(..., env_sharding=...)``)."""
    everywhere = replicated_sharding(mesh)
    return jax.jit(step, in_shardings=(everywhere,), out_shardings=(everywhere, everywhere),
                   donate_argnums=donate_argnums)


def members_per_device(tree: Any) -> dict[jax.Device, int]:
    """How many members (rows of the leading axis) of each leaf's addressable shards each device holds; raises
    if the leaves disagree. A check of the placement (tests, benchmarks)."""
    counts: dict[jax.Device, int] | None = None
    for leaf in jax.tree.leaves(tree):
        leaf_counts: dict[jax.Device, int] = {}
        for shard in leaf.addressable_shards:
            leaf_counts[shard.device] = leaf_counts.get(shard.device, 0) + shard.data.shape[0]
        if counts is None:
            counts = leaf_counts
        elif leaf_counts != counts:
            raise ValueError(f"leaves are placed differently: {leaf_counts} vs {counts}")
    return counts or {}
