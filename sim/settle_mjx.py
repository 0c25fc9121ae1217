"""The batched settle engine on MJX: thousands of drops of one object class in parallel, continuously batched.

One compiled MJX model per object class (table + object, :func:`sim.drops.drop_world`). The single-drop window
update is written for ONE slot and batched with ``jax.vmap`` at :meth:`SettleEngine._windows`; ``batch`` slots run
at once, and a slot whose drop has finished (settled, left the table, or reached the horizon) is refilled with the
next drop of the queue on the device, so the GPU never idles on finished drops. Once the queue is empty, the
slots still busy are moved to smaller batches (*tail stages*, ``tail_shrink``): the last, slowest drops no longer
step a whole batch of finished slots. Runs on CPU (tests, tiny batches) and GPU with the same code.

On several devices (``devices``), each device runs that loop on its own slots and its own contiguous part of the
drops: one program for all of them, ``jax.shard_map`` over a :class:`jax.sharding.Mesh` of the devices, in which
nothing is exchanged between devices, so each device's ``while_loop`` refills and stops on its own. A drop's result
depends only on its release pose (its slot is reset, and its windows are counted, not read off the slot's clock),
and every device runs the one-device program on its slots, so the results are those of one device, in order.
"""

import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import ConfigError
from sim import drops
from sim.mjx_import import mjx
from sim.settle import DROP_SETTLE, SettleParams
from sim.settle_batched import PAD_POSE, StageRun, device_parts, horizon_windows, queue_size, queues, tail_stages

CPU_MAX_BATCH = 2048  # larger MJX batches hung on the CPU backend (see check_cpu_batch)


def check_cpu_batch(batch: int) -> None:
    """Raises ConfigError for more than CPU_MAX_BATCH MJX slots on the CPU backend (callers add which setting)."""
    if jax.default_backend() == "cpu" and batch > CPU_MAX_BATCH:
        raise ConfigError(
            f"{batch} MJX slots on the CPU: batches above {CPU_MAX_BATCH} wedged XLA's CPU runtime here "
            f"(jax 0.10, 2 cores: 4096 slots never finished, at 0 % CPU); use at most {CPU_MAX_BATCH} slots, a GPU, "
            "or MuJoCo C (settle engine 'c', sim.drops.settle_c; faster on CPUs)"
        )


_AXIS = "device"  # the mesh axis the slots and queues are split along


class _Slots(NamedTuple):
    """Loop state of one device: per-slot data and bookkeeping, per-drop results, and the queue head. Across
    devices, every field is the devices' fields concatenated (``head`` one entry per device)."""

    data: mjx.Data  # (B,) batched
    drop: jax.Array  # (B,) drop index held by each slot, -1 when empty
    quiet: jax.Array  # (B,) consecutive quiet windows
    prev: jax.Array  # (B, 7) pose at the last window boundary
    windows: jax.Array  # (B,) windows since release
    head: jax.Array  # () next drop to hand out
    poses: jax.Array  # (N, 7) results
    settled: jax.Array  # (N,)
    left: jax.Array  # (N,)
    t_rest: jax.Array  # (N,) windows from release to the decision


def _quat_angle(a: jax.Array, b: jax.Array) -> jax.Array:
    return 2.0 * jnp.arccos(jnp.clip(jnp.abs(jnp.sum(a * b, axis=-1)), -1.0, 1.0))


class SettleEngine:
    """Compiled continuous-batching settle simulation for one object class.

    Args:
      class_name: Object class.
      batch: Slots simulated at once.
      params: Window settle test and horizon.
      config: Drop physics (:func:`sim.drops.batched_config`).
      windows_per_call: Settle windows per device loop iteration between refills.
      tail_shrink: Once the queue is empty and at most ``batch // tail_shrink`` slots are busy, they continue in a
        batch that much smaller, and so on while a stage holds at least ``min_tail_batch`` slots (each stage is
        one more compiled program). 1 turns tail stages off. The results are the same either way: a drop's state
        moves with it, and each slot is simulated on its own.
      min_tail_batch: Smallest tail stage.
      devices: JAX devices, each running ``batch`` slots on its own contiguous part of each call's drops (None:
        the default device). The results are those of one device.
    """

    def __init__(
        self,
        class_name: str,
        batch: int,
        params: SettleParams = DROP_SETTLE,
        config: ConfigDict | None = None,
        windows_per_call: int = 1,
        tail_shrink: int = 8,
        min_tail_batch: int = 512,
        devices: Sequence[jax.Device] | None = None,
    ):
        self.stages = tail_stages(batch, tail_shrink, min_tail_batch)  # slots per stage: the batch, then the tails
        self.devices = list(devices) if devices else jax.devices()[:1]
        check_cpu_batch(batch * len(self.devices))
        self.mesh = jax.sharding.Mesh(np.array(self.devices), (_AXIS,))
        self._split = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec(_AXIS))
        self.class_name = class_name
        self.batch = batch
        self.params = params
        self.config = config or drops.batched_config()
        self.world = drops.drop_world(class_name, self.config)
        self.model = mjx.put_model(self.world.model)
        self.qadr = int(self.world.object_qpos_adr[0])
        self.vadr = int(self.world.object_dof_adr[0])
        self.window_steps = max(1, round(params.window / self.world.model.opt.timestep))
        self.window_time = self.window_steps * self.world.model.opt.timestep
        self.max_windows = horizon_windows(params.horizon, self.window_time)
        self.windows_per_call = windows_per_call
        self._compiled: dict[int, list[Any]] = {}
        self.stage_log: list[StageRun] = []  # the stages the last settle() ran, in order
        self.compile_seconds = 0.0

    def _reset_slot(self, d: mjx.Data, pose: jax.Array) -> mjx.Data:
        qpos = d.qpos.at[self.qadr : self.qadr + 7].set(pose)
        return d.replace(qpos=qpos, qvel=jnp.zeros_like(d.qvel), qacc_warmstart=jnp.zeros_like(d.qacc_warmstart))

    def _window(self, d: mjx.Data) -> mjx.Data:
        return jax.lax.fori_loop(0, self.window_steps, lambda _, x: mjx.step(self.model, x), d)

    def _start(self, d0: mjx.Data, queue: jax.Array, n_valid: jax.Array) -> _Slots:
        """The first stage's state: slot i holds drop i (rows from ``n_valid`` on are padding, never handed out)."""
        n = queue.shape[0]
        b = self.batch
        first = jnp.arange(b)
        drop0 = jnp.where(first < n_valid, first, -1)
        data0 = jax.vmap(self._reset_slot)(d0, queue[jnp.clip(first, 0, n - 1)])
        return _Slots(
            data=data0,
            drop=drop0,
            quiet=jnp.zeros(b, jnp.int32),
            prev=queue[jnp.clip(first, 0, n - 1)],
            windows=jnp.zeros(b, jnp.int32),
            head=jnp.minimum(b, n_valid).astype(jnp.int32),
            poses=queue,
            settled=jnp.zeros(n, bool),
            left=jnp.zeros(n, bool),
            t_rest=jnp.zeros(n, jnp.int32),
        )

    def _body(self, s: _Slots, queue: jax.Array, n_valid: jax.Array) -> _Slots:
        """Advances every slot by ``windows_per_call`` windows, records finished drops and refills their slots."""
        p = self.params
        tx, ty = self.config.table_center
        hx, hy, _ = self.config.table_half_size
        n = queue.shape[0]
        d = s.data
        for _ in range(self.windows_per_call):
            d = jax.vmap(self._window)(d)
        pose = d.qpos[:, self.qadr : self.qadr + 7]
        still = (jnp.linalg.norm(pose[:, :3] - s.prev[:, :3], axis=-1) < p.pos_tol) & (
            _quat_angle(pose[:, 3:], s.prev[:, 3:]) < p.rot_tol
        )
        quiet = jnp.where(still, s.quiet + self.windows_per_call, 0)
        windows = s.windows + self.windows_per_call
        active = s.drop >= 0
        off = (jnp.abs(pose[:, 0] - tx) > hx) | (jnp.abs(pose[:, 1] - ty) > hy) | (pose[:, 2] < self.config.min_z)
        rest = quiet >= p.n_windows
        finished = active & (rest | off | (windows >= self.max_windows) | ~jnp.isfinite(pose).all(axis=1))
        where = jnp.where(finished, s.drop, n)  # out-of-range rows are dropped by the scatter
        poses = s.poses.at[where].set(pose, mode="drop")
        settled = s.settled.at[where].set(rest & ~off, mode="drop")
        left = s.left.at[where].set(off, mode="drop")
        t_rest = s.t_rest.at[where].set(windows, mode="drop")
        # Refill finished slots from the queue, in slot order.
        rank = jnp.cumsum(finished) - 1
        new = s.head + rank
        take = finished & (new < n_valid)
        drop = jnp.where(finished, jnp.where(take, new, -1), s.drop)
        fresh = queue[jnp.clip(new, 0, n - 1)]
        d_new = jax.vmap(self._reset_slot)(d, fresh)
        d = jax.tree_util.tree_map(lambda a, c: jnp.where(take.reshape((-1,) + (1,) * (a.ndim - 1)), c, a), d, d_new)
        return _Slots(
            data=d,
            drop=drop,
            quiet=jnp.where(finished, 0, quiet),
            prev=jnp.where(take[:, None], fresh, pose),
            windows=jnp.where(finished, 0, windows),
            head=jnp.minimum(s.head + jnp.sum(finished), n_valid).astype(jnp.int32),
            poses=poses,
            settled=settled,
            left=left,
            t_rest=t_rest,
        )

    def _loop(self, s: _Slots, queue: jax.Array, n_valid: jax.Array, stop_at: int) -> _Slots:
        """Runs until no slot is busy, or (``stop_at`` >= 0) the queue is empty with at most ``stop_at`` busy."""

        def running(s: _Slots) -> jax.Array:
            busy = jnp.sum(s.drop >= 0)
            return (busy > 0) & ~((s.head >= n_valid) & (busy <= stop_at))

        return jax.lax.while_loop(running, lambda x: self._body(x, queue, n_valid), s)

    def _stage(self, i: int):
        """Stage i's program: (input state, d0, queue, n_valid) -> state. Stage 0 starts from d0; a tail stage
        takes the previous stage's state and keeps its busy slots (at most its size, by the previous stop)."""
        stop_at = self.stages[i + 1] if i + 1 < len(self.stages) else -1
        size = self.stages[i]

        def program(prev, d0, queue, n_valid):
            if i == 0:
                s = self._start(d0, queue, n_valid)
            else:
                order = jnp.argsort(prev.drop < 0, stable=True)[:size]  # busy slots first

                def keep(a):
                    return a[order]

                s = prev._replace(
                    data=jax.tree_util.tree_map(keep, prev.data),
                    drop=prev.drop[order],
                    quiet=prev.quiet[order],
                    prev=prev.prev[order],
                    windows=prev.windows[order],
                )
            return self._loop(s, queue, n_valid, stop_at)

        def per_device(prev, d0, queue, n_valid):
            """The program on one device's shard: its slots, its queue, its (1,) count and head."""
            if prev is not None:
                prev = prev._replace(head=prev.head[0])
            s = program(prev, d0, queue, n_valid[0])
            return s._replace(head=s.head[None])

        spec = jax.sharding.PartitionSpec(_AXIS)
        # No device reads another's data, so each device's while_loop runs its own number of iterations.
        return jax.shard_map(per_device, mesh=self.mesh, in_specs=spec, out_specs=spec, check_vma=False)

    def _initial(self) -> mjx.Data:
        """Every device's ``batch`` slots at the world's initial state, (devices x batch,) split over the mesh."""
        d = mujoco.MjData(self.world.model)
        mujoco.mj_forward(self.world.model, d)
        d0 = mjx.put_data(self.world.model, d)
        slots = len(self.devices) * self.batch
        return jax.device_put(jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (slots, *x.shape)), d0), self._split)

    def compile(self, n: int) -> float:
        """Compiles the programs (the batch and its tail stages) for a queue of ``n`` drops per device ahead of
        time; returns seconds (0 if cached)."""
        if n in self._compiled:
            return 0.0
        t = time.perf_counter()
        d0 = self._initial()
        queue = jax.ShapeDtypeStruct((len(self.devices) * n, 7), d0.qpos.dtype)
        count = jax.ShapeDtypeStruct((len(self.devices),), jnp.int32)
        programs: list[Any] = []
        state: Any = None
        for i in range(len(self.stages)):
            program = jax.jit(self._stage(i), in_shardings=self._split, out_shardings=self._split)
            lowered = program.lower(state, d0, queue, count)
            programs.append(lowered.compile())
            state = lowered.out_info  # the next stage's input
        self._compiled[n] = programs
        elapsed = time.perf_counter() - t
        self.compile_seconds += elapsed
        return elapsed

    def _settle_queue(self, d0: mjx.Data, queue: jax.Array, counts: list[int], size: int) -> _Slots:
        """Runs the stages on one queue of ``size`` rows per device, ``counts`` of them drops on each device."""
        s: Any = None
        n_valid = jax.device_put(np.array(counts, np.int32), self._split)
        for slots, program in zip(self.stages, self._compiled[size], strict=True):
            busy = sum(min(self.batch, k) for k in counts) if s is None else int(jnp.sum(s.drop >= 0))
            t = time.perf_counter()
            s = jax.block_until_ready(program(s, d0, queue, n_valid))
            self.stage_log.append(StageRun(slots * len(self.devices), busy, time.perf_counter() - t))
        return s

    def settle(self, poses: np.ndarray, queue: int | None = None) -> drops.DropResult:
        """Settles drops released at poses (N, 7); returns their results in the same order.

        The drops are cut into one contiguous part per device (:func:`sim.settle_batched.device_parts`). With
        ``queue``, each device's part goes through the program compiled for ``queue`` drops per device, ``queue`` at
        a time; the last call's unused rows are padding that no slot takes (slots left without a drop still step,
        their results unused), so one compilation serves every count. ``stage_log`` counts the slots and busy drops
        of all devices together.
        """
        poses = drops.check_poses(poses)
        per_device = [poses[part] for part in device_parts(len(poses), len(self.devices))]
        size = queue_size(max(len(p) for p in per_device), queue)
        self.compile(size)
        self.stage_log = []
        d0 = self._initial()
        parts = [list(queues(p, size)) for p in per_device]
        empty = (np.tile(PAD_POSE, (size, 1)), 0)  # a device whose part has fewer queues than another's
        out: list[list[drops.DropResult]] = [[] for _ in per_device]
        for j in range(max(len(p) for p in parts)):
            rows, counts = zip(*(p[j] if j < len(p) else empty for p in parts), strict=True)
            q = jax.device_put(np.concatenate(rows).astype(d0.qpos.dtype), self._split)
            s = self._settle_queue(d0, q, list(counts), size)
            # Each field is the devices' queues one after another: (devices, size, ...).
            final, settled, left, windows = (
                np.asarray(x).reshape(len(counts), size, *x.shape[1:]) for x in (s.poses, s.settled, s.left, s.t_rest)
            )
            for i, k in enumerate(counts):
                out[i].append(
                    drops.DropResult(
                        poses=final[i, :k].astype(float),
                        settled=settled[i, :k],
                        left_table=left[i, :k],
                        time_to_rest=windows[i, :k] * self.window_time,
                    )
                )
        return drops.DropResult.concatenate([r for device in out for r in device])
