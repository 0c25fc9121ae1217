"""One interface for the settle engines, and the registry beside them that picks one by name.

A settle engine takes drops of one object class -- release poses -- and says where they came to rest
(:class:`sim.drops.DropResult`, in the poses' order). The engines answer the same question at different costs:
MuJoCo C one drop after another (``"c"``, :func:`sim.drops.settle_c`, the reference), MJX continuous batching on a
JAX device (``"mjx"``, :class:`sim.settle_mjx.SettleEngine`), the same on MuJoCo Warp (``"warp"``,
:class:`sim.settle_warp.SettleEngine`, a GPU or Warp's CPU device), and one MuJoCo C simulation per group of releases
equal up to a planar motion (``"planar"``, :func:`sim.planar.settle_planar`). docs/BENCHMARKS.md compares their
speed and agreement.

A caller chooses once, at its boundary: :func:`make_engine` builds an engine from one nested config
(:func:`default_config`) and the engine is passed down as a value. The batched engines spread each call's drops over
``devices`` local devices (0: all of them, :mod:`sim.devices`), one contiguous part each, continuously batched on
its own; the results are those of one device. Building the MJX engine imports JAX, building the
Warp engine imports Warp (an optional extra, :data:`INSTALL_WARP`); nothing else here does, so CPU-only callers
never pay either's start-up.
"""

import dataclasses
import functools
from collections.abc import Callable
from concurrent.futures import Executor
from typing import TYPE_CHECKING, ClassVar, NamedTuple, Protocol

import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import ConfigError, unknown
from sim import drops, planar
from sim.devices import jax_devices
from sim.settle import DROP_SETTLE, SettleParams

if TYPE_CHECKING:
    from sim import settle_mjx, settle_warp

INSTALL_WARP = "pip install 'reorientbot[warp]'"  # warp-lang, for the Warp engine


class Engine(Protocol):
    """What every settle engine offers; :func:`make_engine` builds one."""

    @property
    def name(self) -> str:
        """Its name in :data:`ENGINES`."""
        ...

    @property
    def physics(self) -> ConfigDict:
        """The drop physics it simulates (a :func:`sim.drops.drop_world` config): with the poses, what its results
        depend on."""
        ...

    @property
    def batched(self) -> bool:
        """Whether it settles many drops at once in one process (costly to build, e.g. compiled for a device), so
        that callers gather drops for it instead of building one in every worker process."""
        ...

    def settle(self, class_name: str, poses: np.ndarray) -> drops.DropResult:
        """Settles drops of ``class_name`` released at ``poses`` (N, 7); returns their results in the same order."""
        ...


def default_config() -> ConfigDict:
    """The engine's name and its parameters; fields an engine does not use are ignored by it."""
    c = ConfigDict()
    c.name = "c"  # a name in ENGINES
    c.physics = None  # a drop_world config; None: the engine's default_physics
    c.params = ConfigDict(dataclasses.asdict(DROP_SETTLE))  # the drops' window settle test (sim.settle.DROP_SETTLE)
    c.chunks = 1  # c, planar with an executor: each call's simulations split into this many parts on it
    c.devices = 0  # mjx, warp: local devices the drops are split over, each running batch slots; 0: all of them
    c.mjx = ConfigDict()
    c.mjx.batch = 4096  # slots simulated at once on each device
    c.mjx.queue = 8192  # drops per compiled call: one compilation per class serves any count
    c.mjx.windows_per_call = 1
    c.mjx.tail_shrink = 8  # tail stages (sim.settle_mjx.SettleEngine); 1: none
    c.mjx.min_tail_batch = 512
    c.warp = ConfigDict()
    c.warp.batch = 4096  # slots (Warp worlds) simulated at once on each device
    c.warp.queue = 8192  # drops per queue: its buffers and graphs are prepared once per class
    c.warp.tail_shrink = 8  # tail stages (sim.settle_warp.SettleEngine); 1: none
    c.warp.min_tail_batch = 512
    c.warp.windows_per_launch = 1  # windows per graph launch between the host's looks at the counters
    # One Warp device ("cpu", "cuda:0"; then devices is 0 or 1); empty: the devices' first CUDA GPUs (Warp's CPU
    # device where there is none)
    c.warp.device = ""
    c.warp.graph = True  # each window captured as a graph (a CUDA graph on a GPU); False: kernels launched one by one
    return c


class CEngine:
    """MuJoCo C, one drop after another (:func:`sim.drops.settle_c`); with an executor, each call's drops are
    split into ``chunks`` parts settled on it."""

    name: ClassVar[str] = "c"
    batched: ClassVar[bool] = False

    def __init__(self, params: SettleParams, physics: ConfigDict, executor: Executor | None = None, chunks: int = 1):
        self.params = params
        self.physics = physics
        self.executor = executor
        self.chunks = chunks

    def settle(self, class_name: str, poses: np.ndarray) -> drops.DropResult:
        """Settles drops released at ``poses`` (N, 7), in order."""
        run = functools.partial(drops.settle_c, class_name, params=self.params, config=self.physics)
        if self.executor is None or self.chunks <= 1:
            return run(poses)
        parts = np.array_split(drops.check_poses(poses), self.chunks)
        return drops.DropResult.concatenate(list(self.executor.map(run, parts)))


class PlanarEngine:
    """One MuJoCo C simulation per planar group of the releases (:func:`sim.planar.settle_planar`); with an
    executor, each call's groups are split into ``chunks`` parts simulated on it."""

    name: ClassVar[str] = "planar"
    batched: ClassVar[bool] = False

    def __init__(self, params: SettleParams, physics: ConfigDict, executor: Executor | None = None, chunks: int = 1):
        planar.check_physics(physics)
        self.params = params
        self.physics = physics
        self.executor = executor
        self.chunks = chunks
        self.classes: planar.PlanarClasses | None = None  # the groups of the last settle (how many were simulated)

    def settle(self, class_name: str, poses: np.ndarray) -> drops.DropResult:
        """Settles drops released at ``poses`` (N, 7), in order."""
        out = planar.settle_planar(class_name, poses, self.params, self.physics, self.executor, self.chunks)
        self.classes = out.classes
        return out.result


class _PerClass:
    """A batched engine: one device engine per object class (``_build``), built at its first drops and kept, every
    call going through its buffers for ``queue`` drops."""

    batched: ClassVar[bool] = True

    def __init__(self, params: SettleParams, physics: ConfigDict, batch: int, queue: int, what: str):
        if batch < 1 or queue < 1:
            raise ConfigError(f"the {what} engine needs batch >= 1 slots and queue >= 1 drops, got {batch}, {queue}")
        self.params = params
        self.physics = physics
        self.batch = int(batch)
        self.queue = int(queue)
        self._engines: dict = {}

    def _build(self, class_name: str):
        raise NotImplementedError

    def _for_class(self, class_name: str):
        if class_name not in self._engines:
            self._engines[class_name] = self._build(class_name)
        return self._engines[class_name]

    def settle(self, class_name: str, poses: np.ndarray) -> drops.DropResult:
        """Settles drops released at ``poses`` (N, 7), in order."""
        return self._for_class(class_name).settle(poses, queue=self.queue)


class MjxEngine(_PerClass):
    """MJX continuous batching on local JAX devices: one compiled :class:`sim.settle_mjx.SettleEngine` per object
    class, built at its first drops and kept, every call going through its program for ``queue`` drops per device.

    Raises:
      ConfigError: a device count that is negative or above the local devices, too many slots on the CPU, or sizes
        below 1.
    """

    name: ClassVar[str] = "mjx"

    def __init__(self, params: SettleParams, physics: ConfigDict, mjx: ConfigDict, devices: int = 0):
        from sim import settle_mjx

        # Before any work: a class's engine is built at its first drops.
        self.devices = jax_devices(devices, "devices")
        settle_mjx.check_cpu_batch(mjx.batch * len(self.devices))
        super().__init__(params, physics, mjx.batch, mjx.queue, "MJX")
        self._options = {k: int(mjx[k]) for k in ("windows_per_call", "tail_shrink", "min_tail_batch")}

    def _build(self, class_name: str) -> "settle_mjx.SettleEngine":
        from sim import settle_mjx

        return settle_mjx.SettleEngine(
            class_name, self.batch, self.params, self.physics, devices=self.devices, **self._options
        )

    def for_class(self, class_name: str) -> "settle_mjx.SettleEngine":
        """The class's compiled engine (built on first use; its ``compile`` and ``stage_log`` serve benchmarks)."""
        return self._for_class(class_name)


class WarpEngine(_PerClass):
    """MuJoCo Warp continuous batching on Warp devices: per object class, one :class:`sim.settle_warp.SettleEngine`
    (one device) or a :class:`sim.settle_warp.DeviceSplit` of one per device, built at its first drops and kept,
    every call going through its buffers and graphs for ``queue`` drops per device.

    Raises:
      ConfigError: warp-lang is not installed (with :data:`INSTALL_WARP`), an unknown device, a device count that
        is negative or above the devices there are (one on a machine without a CUDA GPU), several devices without
        graphs, or sizes below 1.
    """

    name: ClassVar[str] = "warp"

    def __init__(self, params: SettleParams, physics: ConfigDict, warp: ConfigDict, devices: int = 0):
        try:
            from sim import settle_warp
        except ModuleNotFoundError as e:
            if e.name != "warp":
                raise
            raise ConfigError(f"the warp settle engine needs warp-lang: {INSTALL_WARP}") from None
        super().__init__(params, physics, warp.batch, warp.queue, "Warp")
        if warp.tail_shrink < 1 or warp.min_tail_batch < 1 or warp.windows_per_launch < 1:
            raise ConfigError(
                "the Warp engine needs tail_shrink, min_tail_batch and windows_per_launch >= 1, got "
                f"{warp.tail_shrink}, {warp.min_tail_batch}, {warp.windows_per_launch}"
            )
        # Before any work: an unknown device or a bad count fails here.
        self.devices = settle_warp.warp_devices(devices, warp.device, "devices")
        self.device = self.devices[0]
        self._graph = bool(warp.graph)
        if len(self.devices) > 1 and not self._graph:
            raise ConfigError(
                f"the Warp engine on {len(self.devices)} devices needs warp.graph=True: kernels launched one by one "
                "go to Warp's current device, one per process"
            )
        self._options = {k: int(warp[k]) for k in ("tail_shrink", "min_tail_batch", "windows_per_launch")}

    def _build(self, class_name: str) -> "settle_warp.SettleEngine | settle_warp.DeviceSplit":
        from sim import settle_warp

        engines = [
            settle_warp.SettleEngine(
                class_name,
                self.batch,
                self.params,
                self.physics,
                device=str(device),
                graph=self._graph,
                **self._options,
            )
            for device in self.devices
        ]
        return engines[0] if len(engines) == 1 else settle_warp.DeviceSplit(engines)

    def for_class(self, class_name: str) -> "settle_warp.SettleEngine | settle_warp.DeviceSplit":
        """The class's engine: of one device, or one per device (built on first use; its ``compile`` and
        ``stage_log`` serve benchmarks)."""
        return self._for_class(class_name)


class EngineEntry(NamedTuple):
    """A registered engine: how to build it from a config (given its params, physics and an executor), and the
    drop physics it runs when the config names none."""

    build: Callable[[ConfigDict, SettleParams, ConfigDict, Executor | None], Engine]
    default_physics: Callable[[], ConfigDict]


def _build_mjx(c: ConfigDict, params: SettleParams, physics: ConfigDict, executor: Executor | None) -> Engine:
    if executor is not None:
        raise ConfigError("the mjx settle engine runs on the JAX device; it takes no executor")
    return MjxEngine(params, physics, c.mjx, c.devices)


def _build_warp(c: ConfigDict, params: SettleParams, physics: ConfigDict, executor: Executor | None) -> Engine:
    if executor is not None:
        raise ConfigError("the warp settle engine runs on its Warp device; it takes no executor")
    return WarpEngine(params, physics, c.warp, c.devices)


# The MuJoCo C engines label with the world's physics (what executed releases rest in), the batched ones with
# drops.batched_config (a plane: unchanged by planar moves, and cheap solver caps on a device).
ENGINES: dict[str, EngineEntry] = {
    "c": EngineEntry(lambda c, p, ph, ex: CEngine(p, ph, ex, c.chunks), drops.default_config),
    "mjx": EngineEntry(_build_mjx, drops.batched_config),
    "planar": EngineEntry(lambda c, p, ph, ex: PlanarEngine(p, ph, ex, c.chunks), drops.batched_config),
    "warp": EngineEntry(_build_warp, drops.batched_config),
}
NAMES = tuple(ENGINES)


def _entry(name: str) -> EngineEntry:
    if name not in ENGINES:
        raise ConfigError(unknown("settle engine", name, NAMES))
    return ENGINES[name]


def default_physics(name: str) -> ConfigDict:
    """The drop physics engine ``name`` runs when its config names none; raises ConfigError for an unknown name."""
    return _entry(name).default_physics()


def make_engine(config: ConfigDict | None = None, executor: Executor | None = None) -> Engine:
    """The settle engine a config names (:func:`default_config`: MuJoCo C).

    Args:
      config: Engine config.
      executor: For the MuJoCo C engines (``c``, ``planar``), a pool (e.g. of processes) that each call's
        simulations are spread over, in ``config.chunks`` parts.

    Raises:
      ConfigError: an unknown name, or parameters the engine cannot run.
    """
    c = config or default_config()
    entry = _entry(c.name)
    physics = c.physics if c.physics is not None else entry.default_physics()
    return entry.build(c, SettleParams(**c.params.to_dict()), physics, executor)
