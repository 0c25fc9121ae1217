"""How many of this host's devices a run spreads over: one count in a config (``devices``: 0 for all of them),
resolved once, at the boundary, into the devices themselves.

The settle engines (:mod:`sim.settle_engines`: JAX devices for MJX, Warp devices for MuJoCo Warp) and training
(:mod:`learn.train`: JAX devices) read the same kind of count and say the same things about a bad one. Importing
this module imports neither JAX nor Warp.
"""

from collections.abc import Sequence
from typing import TypeVar

from rbcore.errors import ConfigError

T = TypeVar("T")

ALL = 0  # a device count meaning every local device


def choose(count: int, available: Sequence[T], field: str, what: str) -> list[T]:
    """The first ``count`` of ``available`` (``count`` 0: all of them).

    Args:
      count: Devices wanted; 0 (:data:`ALL`) for all.
      available: The local devices, in order.
      field: The config field that set ``count``, for the message (``devices``, ``config.devices``).
      what: What the devices are, for the message (``local JAX devices``).

    Raises:
      ConfigError: ``count`` is not an integer, is negative or exceeds the devices there are.
    """
    if isinstance(count, bool) or not isinstance(count, int):
        raise ConfigError(f"{field} must be an integer (0: all local devices), got {count!r}")
    n = len(available)
    if count < 0 or count > n:
        listed = ", ".join(str(d) for d in available)
        raise ConfigError(f"{field}={count}: this host has {n} {what} ({listed}); use 0 (all of them) or 1 to {n}")
    return list(available[: count or n])


def jax_devices(count: int, field: str = "devices") -> list:
    """The first ``count`` local JAX devices (0: all), in ``jax.local_devices()`` order; raises ConfigError as
    :func:`choose` does."""
    import jax

    local = jax.local_devices()
    return choose(count, local, field, "local JAX devices")
