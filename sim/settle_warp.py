"""The batched settle engine on MuJoCo Warp: thousands of drops of one object class in parallel, continuously batched.

Native MuJoCo Warp (the ``mujoco_warp`` that mujoco-mjx vendors, driven through Warp, not through JAX), one model
per object class (table + object, :func:`sim.drops.drop_world`) and one Warp world per slot. Everything a window
needs runs on the Warp device: its steps, then one kernel that applies the window settle test to every slot
(:mod:`sim.settle`), writes the results of the drops that finished (settled, left the table, reached the horizon, or
became non-finite) and refills their slots with the next drops of the queue. Once the queue is empty, the slots
still busy move to smaller batches (tail stages, :func:`sim.settle_batched.tail_stages`), as in the MJX engine
(:mod:`sim.settle_mjx`), whose semantics this engine mirrors: same physics, same test, same result fields.

The window is captured once per stage as a graph (``wp.ScopedCapture``) and replayed with ``wp.capture_launch``: a
CUDA graph on a GPU; Warp records and replays graphs on its CPU device too, which is how the tests run this path.
The host only reads three counters after each launch, to know when a stage is done.

On several GPUs, :class:`DeviceSplit` runs one engine per device, each on its own contiguous part of a call's drops,
from a host thread of its own. Warp's current device is one per process, so everything those threads launch names
its device; what relies on the current device (building the worlds, capturing the graphs) runs first, in one thread.

Importing this module imports Warp; callers that may run without it go through :mod:`sim.settle_engines`, which
says how to install it.
"""

import contextlib
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple, no_type_check

import mujoco
import numpy as np
import warp as wp
from ml_collections import ConfigDict

from rbcore.errors import ConfigError
from sim import drops
from sim.devices import choose
from sim.settle import DROP_SETTLE, SettleParams
from sim.settle_batched import StageRun, device_parts, horizon_windows, queue_size, queues, tail_stages

# Warp logs its start-up and every kernel it compiles at INFO level on stdout, where `rb` commands print JSON.
wp.config.log_level = wp.LOG_WARNING
with contextlib.redirect_stdout(sys.stderr):
    from mujoco.mjx.third_party import mujoco_warp as mjw

# Overflows that change the physics (contacts or constraint rows dropped). Hitting the solver's iteration caps is
# not one: the batched physics caps them on purpose (sim.drops.batched_config).
_HARMFUL_OVERFLOW = int(mjw.OverflowType.ALL & ~(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS))

# The queue's counters: next drop to hand out, drops in the queue (the rest are padding), slots busy after a window.
_HEAD = wp.constant(0)
_N_VALID = wp.constant(1)
_BUSY = wp.constant(2)


@wp.struct
class _Rules:
    """The window settle test and the table's footprint (``center`` +- ``half``, above ``min_z``)."""

    qadr: int  # the object's free joint in qpos
    pos_tol: float
    rot_tol: float
    n_windows: int  # quiet windows in a row that settle a drop
    max_windows: int  # windows that reach the horizon
    center: wp.vec2
    half: wp.vec2
    min_z: float


@wp.struct
class _Queue:
    """A queue of ``Q`` drops on the device, its results by drop, and its counters."""

    poses: wp.array2d[float]  # (Q, 7) release poses
    count: wp.array[int]  # (3,) _HEAD, _N_VALID, _BUSY
    pose: wp.array2d[float]  # (Q, 7) final poses
    settled: wp.array[int]  # (Q,)
    left: wp.array[int]  # (Q,)
    windows: wp.array[int]  # (Q,) windows from release to the decision


@wp.struct
class _Slots:
    """The bookkeeping of one stage's ``S`` slots (its worlds)."""

    drop: wp.array[int]  # (S,) drop held, -1: none
    quiet: wp.array[int]  # (S,) quiet windows in a row
    windows: wp.array[int]  # (S,) windows since release
    prev: wp.array2d[float]  # (S, 7) pose at the last window boundary


@wp.struct
class _State:
    """The state of a stage's worlds that a drop carries (views of its mujoco_warp Data's arrays)."""

    qpos: wp.array2d[float]
    qvel: wp.array2d[float]
    qacc_warmstart: wp.array2d[float]  # the solver's warm start


@wp.func
@no_type_check  # Warp's kernel language, compiled by Warp: not Python that mypy can type
def _release(
    i: int,
    row: int,
    r: _Rules,
    q: _Queue,
    s: _Slots,
    w: _State,
):
    """Puts slot i's object at rest at queue row ``row`` (the state a drop starts from) and clears its history."""
    for j in range(7):
        w.qpos[i, r.qadr + j] = q.poses[row, j]
        s.prev[i, j] = q.poses[row, j]
    for j in range(w.qvel.shape[1]):
        w.qvel[i, j] = 0.0
        w.qacc_warmstart[i, j] = 0.0
    s.quiet[i] = 0
    s.windows[i] = 0


@wp.kernel
@no_type_check
def _start(
    r: _Rules,
    q: _Queue,
    s: _Slots,
    w: _State,
):
    """A queue's first stage: slot i holds drop i; slots beyond the drops hold a copy of a row, results unused."""
    i = wp.tid()
    n_valid = q.count[_N_VALID]
    if i == 0:
        q.count[_HEAD] = wp.min(s.drop.shape[0], n_valid)
    s.drop[i] = wp.where(i < n_valid, i, -1)
    _release(i, wp.min(i, q.poses.shape[0] - 1), r, q, s, w)


@wp.kernel
@no_type_check
def _clear_busy(q: _Queue):
    q.count[_BUSY] = 0


@wp.kernel
@no_type_check
def _window_end(
    r: _Rules,
    q: _Queue,
    s: _Slots,
    w: _State,
):
    """After a window: the settle test of each busy slot; a finished drop's result, and its slot refilled."""
    i = wp.tid()
    d = s.drop[i]
    if d < 0:
        return
    moved = 0.0
    for j in range(3):
        delta = w.qpos[i, r.qadr + j] - s.prev[i, j]
        moved += delta * delta
    dot = 0.0
    for j in range(3, 7):
        dot += w.qpos[i, r.qadr + j] * s.prev[i, j]
    finite = True
    for j in range(7):
        if not wp.isfinite(w.qpos[i, r.qadr + j]):
            finite = False
    turned = 2.0 * wp.acos(wp.clamp(wp.abs(dot), -1.0, 1.0))
    still = wp.sqrt(moved) < r.pos_tol and turned < r.rot_tol
    quiet = wp.where(still, s.quiet[i] + 1, 0)
    windows = s.windows[i] + 1
    x = w.qpos[i, r.qadr + 0]
    y = w.qpos[i, r.qadr + 1]
    z = w.qpos[i, r.qadr + 2]
    off = wp.abs(x - r.center[0]) > r.half[0] or wp.abs(y - r.center[1]) > r.half[1] or z < r.min_z
    rest = quiet >= r.n_windows
    if rest or off or windows >= r.max_windows or not finite:
        for j in range(7):
            q.pose[d, j] = w.qpos[i, r.qadr + j]
        q.settled[d] = wp.where(rest and not off, 1, 0)
        q.left[d] = wp.where(off, 1, 0)
        q.windows[d] = windows
        k = wp.atomic_add(q.count, _HEAD, 1)  # slots take the next drops in any order: each drop is on its own
        if k < q.count[_N_VALID]:
            s.drop[i] = k
            _release(i, k, r, q, s, w)
            wp.atomic_add(q.count, _BUSY, 1)
        else:
            s.drop[i] = -1
            if not finite:  # an empty slot still steps: not with a non-finite state
                _release(i, q.poses.shape[0] - 1, r, q, s, w)
    else:
        s.quiet[i] = quiet
        s.windows[i] = windows
        for j in range(7):
            s.prev[i, j] = w.qpos[i, r.qadr + j]
        wp.atomic_add(q.count, _BUSY, 1)


@wp.kernel
@no_type_check
def _gather(
    r: _Rules,
    q: _Queue,
    keep: wp.array[int],
    n_keep: int,
    src: _Slots,
    src_w: _State,
    dst: _Slots,
    dst_w: _State,
):
    """A tail stage's slot j takes over busy slot ``keep[j]`` of the previous stage: its drop, history and
    state (positions, velocities, the solver's warm start); slots from ``n_keep`` on are empty."""
    j = wp.tid()
    if j >= n_keep:
        dst.drop[j] = -1
        _release(j, q.poses.shape[0] - 1, r, q, dst, dst_w)
        return
    i = keep[j]
    dst.drop[j] = src.drop[i]
    dst.quiet[j] = src.quiet[i]
    dst.windows[j] = src.windows[i]
    for k in range(7):
        dst.prev[j, k] = src.prev[i, k]
    for k in range(src_w.qpos.shape[1]):
        dst_w.qpos[j, k] = src_w.qpos[i, k]
    for k in range(src_w.qvel.shape[1]):
        dst_w.qvel[j, k] = src_w.qvel[i, k]
        dst_w.qacc_warmstart[j, k] = src_w.qacc_warmstart[i, k]


# Host code holds the structs as Any: their fields are Warp arrays, whose Python methods mypy does not see.
def _new_queue(n: int) -> Any:
    q: Any = _Queue()
    q.poses = wp.zeros((n, 7), dtype=float)
    q.count = wp.zeros(3, dtype=int)
    q.pose = wp.zeros((n, 7), dtype=float)
    q.settled = wp.zeros(n, dtype=int)
    q.left = wp.zeros(n, dtype=int)
    q.windows = wp.zeros(n, dtype=int)
    return q


def _new_slots(n: int) -> Any:
    s: Any = _Slots()
    s.drop = wp.full(n, -1, dtype=int)
    s.quiet = wp.zeros(n, dtype=int)
    s.windows = wp.zeros(n, dtype=int)
    s.prev = wp.zeros((n, 7), dtype=float)
    return s


def warp_device(name: str | None = None) -> Any:
    """The Warp device ``name`` ("cpu", "cuda:0", ...; None or "": Warp's preferred one, a GPU where there is one).

    Raises:
      ConfigError: no such device here, naming those there are.
    """
    try:
        return wp.get_device(name or None)
    except (ValueError, RuntimeError) as e:
        known = ", ".join(str(d) for d in wp.get_devices())
        raise ConfigError(f"no Warp device {name!r} here ({e}); devices: {known}") from None


def warp_devices(count: int, name: str = "", field: str = "devices") -> list[Any]:
    """The Warp devices a count of them gives (:mod:`sim.devices`): with ``name``, that one device (``count`` 0 or
    1); otherwise the first ``count`` CUDA devices (0: all), or Warp's CPU device where there is no GPU (Warp has
    one CPU device, so only 0 or 1 there).

    Raises:
      ConfigError: an unknown device, or a count that is negative, above the devices there are, or above 1 with
        ``name``.
    """
    if name:
        if count not in (0, 1):
            raise ConfigError(f"{field}={count} with Warp device {name!r}: one named device is 0 or 1 devices")
        return [warp_device(name)]
    cuda = list(wp.get_cuda_devices())
    if cuda:
        return choose(count, cuda, field, "Warp CUDA devices")
    return choose(count, [wp.get_device("cpu")], field, "Warp device, its CPU device (no CUDA GPU here)")


def card(dev: Any) -> str:
    """What a Warp device is, for benchmark records: the GPU's name, or the CPU with its core count."""
    import os

    return str(dev.name) if dev.is_cuda else f"CPU ({os.cpu_count()} cores)"


class _Stage(NamedTuple):
    """One stage's worlds and slots, and its window as a graph (None: replayed as a plain loop of launches)."""

    data: Any  # mujoco_warp Data of ``slots`` worlds
    slots: Any  # _Slots
    graph: Any


class SettleEngine:
    """Continuous-batching settle simulation of one object class on MuJoCo Warp.

    Args:
      class_name: Object class.
      batch: Slots (Warp worlds) simulated at once.
      params: Window settle test and horizon.
      config: Drop physics (:func:`sim.drops.batched_config`).
      tail_shrink: Once the queue is empty and at most ``batch // tail_shrink`` slots are busy, they continue in a
        batch that much smaller, and so on while a stage holds at least ``min_tail_batch`` slots (one more set of
        worlds and one more graph each). 1 turns tail stages off. The results are the same either way: a drop's
        state moves with it, and each world is simulated on its own.
      min_tail_batch: Smallest tail stage.
      windows_per_launch: Windows per graph launch, between the host's looks at the counters (the test and the
        refills run after every window either way; more windows per launch only let a finished stage run on a
        little).
      device: Warp device ("cpu", "cuda:0"; None: Warp's preferred one).
      graph: Capture each stage's window as a graph; False: launch every kernel from Python (the same work).

    Raises:
      ValueError: sizes below 1. ConfigError: an unknown device.
    """

    def __init__(
        self,
        class_name: str,
        batch: int,
        params: SettleParams = DROP_SETTLE,
        config: ConfigDict | None = None,
        tail_shrink: int = 8,
        min_tail_batch: int = 512,
        windows_per_launch: int = 1,
        device: str | None = None,
        graph: bool = True,
    ):
        self.stages = tail_stages(batch, tail_shrink, min_tail_batch)  # slots per stage: the batch, then the tails
        if windows_per_launch < 1:
            raise ValueError(f"windows_per_launch must be >= 1, got {windows_per_launch}")
        self.device = warp_device(device)
        self.class_name = class_name
        self.batch = batch
        self.params = params
        self.config = config or drops.batched_config()
        self.world = drops.drop_world(class_name, self.config)
        m = self.world.model
        self.window_steps = max(1, round(params.window / m.opt.timestep))
        self.window_time = self.window_steps * m.opt.timestep
        self.windows_per_launch = windows_per_launch
        self.use_graph = graph
        tx, ty = self.config.table_center
        hx, hy, _ = self.config.table_half_size
        self._rules = _Rules()
        self._rules.qadr = int(self.world.object_qpos_adr[0])
        self._rules.pos_tol = params.pos_tol
        self._rules.rot_tol = params.rot_tol
        self._rules.n_windows = params.n_windows
        # MuJoCo C's loop (sim.drops.settle_c) runs windows while the time is below horizon - 1e-9.
        self._rules.max_windows = horizon_windows(params.horizon, self.window_time)
        self._rules.center = wp.vec2(tx, ty)
        self._rules.half = wp.vec2(hx, hy)
        self._rules.min_z = self.config.min_z
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        with wp.ScopedDevice(self.device):
            self.model = mjw.put_model(m)
            self.model.opt.warn_overflow = 0  # kernels would print to stdout; overflows are checked per queue
            self._data = [mjw.put_data(m, d, nworld=size) for size in self.stages]
            self._slots = [_new_slots(size) for size in self.stages]
        self._queues: dict[int, tuple[Any, list[_Stage]]] = {}  # by queue size: its _Queue and stages
        self.stage_log: list[StageRun] = []  # the stages the last settle() ran, in order
        self.compile_seconds = 0.0

    def _window(self, q: Any, data: Any, s: Any) -> None:
        """The launches of ``windows_per_launch`` windows of one stage (recorded into its graph, or run)."""
        state = [self._rules, q, s, _state(data)]
        for _ in range(self.windows_per_launch):
            for _ in range(self.window_steps):
                mjw.step(self.model, data)
            wp.launch(_clear_busy, dim=1, inputs=[q])
            wp.launch(_window_end, dim=data.nworld, inputs=state)

    def compile(self, n: int) -> float:
        """Prepares a queue of ``n`` drops ahead of time: its buffers, the kernels (compiled once per machine and
        kept in Warp's cache) and each stage's graph; returns seconds (0 if already prepared)."""
        if n in self._queues:
            return 0.0
        t = time.perf_counter()
        with wp.ScopedDevice(self.device):
            q = _new_queue(n)
            stages = []
            for data, s in zip(self._data, self._slots, strict=True):
                # One window with every slot empty loads every kernel before a capture, which must not compile.
                s.drop.fill_(-1)
                self._window(q, data, s)
                graph = None
                if self.use_graph:
                    with wp.ScopedCapture() as capture:
                        self._window(q, data, s)
                    graph = capture.graph
                stages.append(_Stage(data, s, graph))
            wp.synchronize_device()
        self._queues[n] = (q, stages)
        elapsed = time.perf_counter() - t
        self.compile_seconds += elapsed
        return elapsed

    def _run(self, q: Any, stage: _Stage, stop_at: int) -> int:
        """Runs a stage until no slot is busy, or (``stop_at`` >= 0) the queue is empty with at most ``stop_at``
        busy; returns the slots busy then."""
        while True:
            if stage.graph is not None:
                wp.capture_launch(stage.graph)
            else:
                with wp.ScopedDevice(self.device):
                    self._window(q, stage.data, stage.slots)
            head, n_valid, busy = (int(v) for v in q.count.numpy())
            if busy == 0 or (head >= n_valid and busy <= stop_at):
                return busy

    def _settle_queue(self, q: Any, stages: list[_Stage], rows: np.ndarray, k: int) -> None:
        q.poses.assign(rows.astype(np.float32))
        q.count.assign(np.array([0, k, 0], dtype=np.int32))
        first = stages[0]
        for stage in stages:
            stage.data.overflow.zero_()
        r = self._rules
        dev = self.device  # named at every launch: the current device is the process's (see DeviceSplit)
        wp.launch(_start, dim=first.data.nworld, inputs=[r, q, first.slots, _state(first.data)], device=dev)
        busy = min(self.batch, k)
        for i, stage in enumerate(stages):
            if i > 0:
                prev = stages[i - 1]
                drop = prev.slots.drop.numpy()
                keep: Any = wp.array(np.flatnonzero(drop >= 0).astype(np.int32), dtype=int, device=dev)
                wp.launch(
                    _gather,
                    dim=stage.data.nworld,
                    inputs=[r, q, keep, busy, prev.slots, _state(prev.data), stage.slots, _state(stage.data)],
                    device=dev,
                )
            stop_at = self.stages[i + 1] if i + 1 < len(self.stages) else -1
            t = time.perf_counter()
            left = self._run(q, stage, stop_at)
            self.stage_log.append(StageRun(self.stages[i], busy, time.perf_counter() - t))
            busy = left
            if busy == 0:
                break
        for size, stage in zip(self.stages, stages, strict=True):
            bad = stage.data.overflow.numpy() & _HARMFUL_OVERFLOW
            if bad.any():
                kinds = mjw.OverflowType(int(np.bitwise_or.reduce(bad)))
                raise RuntimeError(
                    f"MuJoCo Warp overflowed ({kinds!r}) in {int(np.count_nonzero(bad))} of {size} worlds settling "
                    f"{self.class_name}: contacts or constraint rows were dropped, so those drops are not the "
                    "physics of the other engines"
                )

    def settle(self, poses: np.ndarray, queue: int | None = None) -> drops.DropResult:
        """Settles drops released at poses (N, 7); returns their results in the same order.

        With ``queue``, the drops go through the buffers and graphs prepared for ``queue`` drops, ``queue`` at a
        time; the last queue's unused rows are padding that no slot takes (slots left without a drop still step,
        their results unused), so one preparation serves every count.
        """
        poses = drops.check_poses(poses)
        size = queue_size(len(poses), queue)
        self.compile(size)
        self.stage_log = []
        q, stages = self._queues[size]
        out = []
        for rows, k in queues(poses, size):
            self._settle_queue(q, stages, rows, k)
            out.append(
                drops.DropResult(
                    poses=q.pose.numpy()[:k].astype(float),
                    settled=q.settled.numpy()[:k].astype(bool),
                    left_table=q.left.numpy()[:k].astype(bool),
                    time_to_rest=q.windows.numpy()[:k] * self.window_time,
                )
            )
        return drops.DropResult.concatenate(out)


class DeviceSplit:
    """One :class:`SettleEngine` per Warp device, each settling a contiguous part of every call's drops
    (:func:`sim.settle_batched.device_parts`) from a host thread of its own (engines sharing a device: one after
    another); the results in the drops' order.

    Each engine's worlds are simulated on their own (see :class:`SettleEngine`), so the results are those of one
    engine given all the drops.

    Args:
      engines: Engines of one class and one batch, one per device (two on one device share it: the tests run two
        on Warp's CPU device), each replaying graphs.

    Raises:
      ValueError: no engines, engines of other classes or batches, or without graphs.
    """

    def __init__(self, engines: Sequence[SettleEngine]):
        if not engines:
            raise ValueError("DeviceSplit needs at least one engine")
        first = engines[0]
        if any((e.class_name, e.batch, e.stages) != (first.class_name, first.batch, first.stages) for e in engines):
            raise ValueError("DeviceSplit's engines must settle one class in one batch")
        for e in engines:
            if not e.use_graph:
                raise ValueError(
                    "DeviceSplit's engines replay graphs: kernels launched one by one from Python go "
                    "to Warp's current device, one per process"
                )
        self.engines = list(engines)
        self.class_name, self.batch, self.stages = first.class_name, first.batch, first.stages
        self.devices = [e.device for e in engines]

    @property
    def stage_log(self) -> list[StageRun]:
        """The stages the last settle() ran: each device's, device after device."""
        return [r for e in self.engines for r in e.stage_log]

    @property
    def compile_seconds(self) -> float:
        """Seconds spent preparing queues, all devices together."""
        return sum(e.compile_seconds for e in self.engines)

    def compile(self, n: int) -> float:
        """Prepares a queue of ``n`` drops on every device, one after another (capturing relies on the current
        device); returns seconds."""
        return sum(e.compile(n) for e in self.engines)

    def settle(self, poses: np.ndarray, queue: int | None = None) -> drops.DropResult:
        """Settles drops released at poses (N, 7), device i the i-th contiguous part; returns the results in the
        poses' order. ``queue`` is each engine's (:meth:`SettleEngine.settle`)."""
        poses = drops.check_poses(poses)
        parts = [poses[part] for part in device_parts(len(poses), len(self.engines))]
        size = queue_size(max(len(p) for p in parts), queue)
        self.compile(size)  # here, not in the threads
        if len({str(d) for d in self.devices}) < len(self.engines):
            # Engines sharing a device (the tests' two on the CPU) settle one after another: launches on one device
            # from several host threads at once are not safe (a CI run crashed in them).
            results = [e.settle(p, queue=size) for e, p in zip(self.engines, parts, strict=True)]
        else:
            with ThreadPoolExecutor(len(self.engines)) as pool:
                results = list(pool.map(lambda e, p: e.settle(p, queue=size), self.engines, parts))
        return drops.DropResult.concatenate(results)


def _state(data: Any) -> Any:
    """The :class:`_State` of a mujoco_warp Data."""
    w: Any = _State()
    w.qpos, w.qvel, w.qacc_warmstart = data.qpos, data.qvel, data.qacc_warmstart
    return w
