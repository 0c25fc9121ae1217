"""Data-parallel training over local JAX devices: a :class:`jax.sharding.Mesh` with one ``data`` axis.

Each batch is split along its leading axis over the mesh's devices and the training state (parameters, optimizer
state) is replicated on all of them; the jitted step is the one-device step, and jit's sharding propagation
all-reduces the gradients (the loss is a mean over the whole batch). The global batch stays the config's
``batch_size``, so the same data and seed order give the updates of one device, up to the order of float sums.
"""

from typing import Any, NamedTuple

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rbcore.errors import ConfigError
from sim.devices import jax_devices

AXIS = "data"


class DataParallel(NamedTuple):
    """The mesh a run trains on and the two placements it uses.

    Attributes:
      mesh: The devices, along :data:`AXIS`.
      split: Arrays split along their leading axis over the devices (batches).
      replicated: Arrays whole on every device (the training state).
    """

    mesh: Mesh
    split: NamedSharding
    replicated: NamedSharding

    @property
    def size(self) -> int:
        """Devices in the mesh."""
        return int(self.mesh.devices.size)

    def put_batch(self, tree: Any) -> Any:
        """A pytree of host arrays with a leading batch axis, split over the devices."""
        return jax.device_put(tree, self.split)

    def put_eval_batch(self, tree: Any, n: int) -> Any:
        """An evaluation batch of ``n`` samples: split where ``n`` divides over the devices, else whole on each (a
        split's last batch may be short; it costs each device the whole batch, not other results)."""
        return jax.device_put(tree, self.split if n % self.size == 0 else self.replicated)

    def put_state(self, tree: Any) -> Any:
        """A pytree (the training state) replicated on every device."""
        return jax.device_put(tree, self.replicated)


def data_parallel(count: int, batch_size: int, field: str = "config.devices") -> DataParallel:
    """The mesh of the first ``count`` local JAX devices (0: all) for batches of ``batch_size``.

    Raises:
      ConfigError: a count that is negative or above the local devices, or a batch size it does not divide.
    """
    devices = jax_devices(count, field)
    if batch_size % len(devices):
        raise ConfigError(
            f"config.batch_size={batch_size} does not split over {len(devices)} devices ({field}={count}): use a "
            f"multiple of {len(devices)}, or another device count"
        )
    mesh = Mesh(devices, (AXIS,))
    return DataParallel(mesh, NamedSharding(mesh, PartitionSpec(AXIS)), NamedSharding(mesh, PartitionSpec()))
