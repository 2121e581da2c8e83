"""Data-parallel training over every local device (and, when configured, several hosts).

One 1-D mesh with axis ``"batch"``: each batch is split along its first axis across the devices,
parameters, batch-norm state and optimiser state are replicated. The train step is the same jitted
function as on one device; XLA's partitioner inserts the all-reduces. Two consequences, both
deliberate and both different from the original four-GPU ``nn.DataParallel`` runs (reference
section 10.13):

* Batch-norm statistics are global: the mean and variance of every BN are taken over the whole
  batch on all devices, so a run on 1 device and on 8 computes the same function (up to float
  summation order). The original normalised each GPU's 16 samples with their own statistics and
  kept replica 0's running statistics only.
* The reference shift-position gradient ``0.01 * sign(raw)`` is taken once, of the whole batch's
  raw gradient. The original summed one sign per GPU, so its ypos steps could be up to 4x larger
  (4 agreeing signs) or cancel out.

Multi-host: with ``distributed: true`` the process calls ``jax.distributed.initialize`` (arguments
from the config, or from the cluster environment when left empty) before anything touches a device;
the mesh then spans every device of every process, and each process feeds the rows of the global
batch that its devices hold. On CPU the cross-process all-reduces go through gloo (TCP), which
:func:`initialize` selects unless ``JAX_CPU_COLLECTIVES_IMPLEMENTATION`` asks for another
implementation (``mpi``). Every process loads the whole dataset and computes the same batch order;
the outputs of the steps (loss, metrics, new params) are replicated, so every process reads the
same numbers (docs/training.md "Several devices and hosts"; tests/test_distributed.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxshift.data import Batch

BATCH_AXIS = "batch"


@dataclass(frozen=True)
class ParallelConfig:
    """devices: how many devices to use (0 = all of them). distributed: call jax.distributed.initialize
    with coordinator_address / num_processes / process_id (None = let JAX read the cluster environment)."""

    devices: int = 0
    distributed: bool = False
    coordinator_address: str | None = None
    num_processes: int | None = None
    process_id: int | None = None

    def __post_init__(self) -> None:
        if self.devices < 0:
            raise ValueError(f"devices must be >= 0 (0 = all), got {self.devices}")


_initialized = False


def initialize(config: ParallelConfig) -> None:
    """Join the multi-host job when configured; a no-op otherwise (and on a second call). Must run
    before anything starts a JAX backend (:func:`jaxshift.train.prepare` calls it first)."""
    global _initialized
    if not config.distributed or _initialized:
        return
    if jax.config.jax_cpu_collectives_implementation is None:
        # Without an implementation the CPU client runs each process's devices alone and a
        # cross-process all-reduce fails; gloo needs nothing but TCP between the hosts.
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=config.coordinator_address,
        num_processes=config.num_processes,
        process_id=config.process_id,
    )
    _initialized = True


@dataclass(frozen=True)
class DataParallel:
    """The mesh and the two shardings the trainer needs."""

    mesh: Mesh

    @property
    def num_devices(self) -> int:
        return self.mesh.devices.size

    @property
    def replicated(self) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec())

    @property
    def batch_sharded(self) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec(BATCH_AXIS))

    def check_batch_size(self, batch_size: int, what: str = "batch_size") -> None:
        if batch_size % self.num_devices:
            raise ValueError(
                f"{what} {batch_size} is not divisible by the {self.num_devices} devices of the data-parallel "
                f"mesh; choose a multiple of {self.num_devices} or set parallel.devices"
            )

    def replicate(self, tree: Any) -> Any:
        """Host or device arrays -> the same tree, replicated on every device of the mesh."""
        if jax.process_count() == 1:
            return jax.device_put(tree, self.replicated)
        return jax.tree.map(
            lambda leaf: jax.make_array_from_process_local_data(self.replicated, np.asarray(leaf)), tree
        )

    def place_batch(self, x: np.ndarray, labels: np.ndarray, valid: np.ndarray) -> Batch:
        """Host batch -> device batch split along axis 0. With several processes, every process passes
        the global batch and contributes the rows its own devices hold."""
        if jax.process_count() == 1:
            return Batch(*jax.device_put((x, labels, valid), self.batch_sharded))
        local = self.process_rows(x.shape[0])
        return Batch(*(
            jax.make_array_from_process_local_data(self.batch_sharded, array[local], array.shape)
            for array in (x, labels, valid)
        ))

    def process_rows(self, global_batch: int) -> slice:
        """The rows of a ``global_batch``-row batch that this process's devices hold: where the batch
        sharding puts them (the mesh's device order, not the process index, decides), one
        contiguous block since each process's devices are neighbours on the mesh."""
        shards = self.batch_sharded.addressable_devices_indices_map((global_batch,))
        blocks = sorted({index[0].indices(global_batch)[:2] for index in shards.values()})
        start, stop = blocks[0][0], blocks[-1][1]
        if sum(end - begin for begin, end in blocks) != stop - start:
            raise ValueError(f"this process's devices hold rows {blocks} of the batch, not one block")
        return slice(start, stop)


def make_data_parallel(config: ParallelConfig) -> DataParallel:
    """The batch mesh over ``config.devices`` devices (all when 0), after joining a multi-host job."""
    initialize(config)
    devices = jax.devices()
    if config.devices and jax.process_count() > 1:
        raise ValueError(f"parallel.devices={config.devices} with {jax.process_count()} processes: a multi-process "
                         "run uses every device of every process (parallel.devices: 0)")
    if config.devices:
        if config.devices > len(devices):
            raise ValueError(f"parallel.devices={config.devices} but only {len(devices)} device(s) are available")
        devices = devices[: config.devices]
    return DataParallel(Mesh(np.array(devices), (BATCH_AXIS,)))


def to_host(tree: Any) -> Any:
    """Device tree -> numpy tree (replicated arrays are read from this process's own copy)."""
    return jax.tree.map(lambda leaf: np.asarray(jax.device_get(leaf)), tree)
