"""What the batched settle engines share: MJX (:mod:`sim.settle_mjx`) and MuJoCo Warp (:mod:`sim.settle_warp`).

Both run ``batch`` slots of one object class at once, refill a slot whose drop has finished with the next drop of
a fixed-size queue on the device, and, once the queue is empty, move the slots still busy to smaller batches
(*tail stages*). The sizes of those stages, the record of what each stage ran, the horizon in windows, how a call's
drops are cut into queues (the last one padded with rows no slot takes) and into contiguous parts, one per device,
are the same for both, and stated here once. Nothing here imports JAX or Warp.
"""

import itertools
import math
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

# Padding rows of a queue, never handed to a slot: an upright object above the table's middle.
PAD_POSE = np.array([0.4, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])


class StageRun(NamedTuple):
    """One stage of one queue of a batched engine's settle: its slots, the drops busy as it began, wall seconds."""

    slots: int
    busy_at_start: int
    seconds: float


def tail_stages(batch: int, tail_shrink: int, min_tail_batch: int) -> list[int]:
    """Slots per stage: ``batch``, then each ``tail_shrink`` times smaller while a stage keeps ``min_tail_batch``.

    Raises:
      ValueError: ``batch``, ``tail_shrink`` or ``min_tail_batch`` below 1.
    """
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    if tail_shrink < 1 or min_tail_batch < 1:
        raise ValueError(f"tail_shrink and min_tail_batch must be >= 1, got {tail_shrink}, {min_tail_batch}")
    stages = [batch]
    while tail_shrink > 1 and stages[-1] // tail_shrink >= min_tail_batch:
        stages.append(stages[-1] // tail_shrink)
    return stages


def horizon_windows(horizon: float, window_time: float) -> int:
    """Windows a drop runs before it reaches the horizon: MuJoCo C's loop (:func:`sim.drops.settle_c`) runs windows
    while the time is below ``horizon - 1e-9``. Counting windows, not summing float time, makes a drop's decision
    independent of when (and in which slot) it was released."""
    return max(1, math.ceil((horizon - 1e-9) / window_time))


def device_parts(n_drops: int, n_devices: int) -> list[slice]:
    """A call's drops cut into ``n_devices`` contiguous parts, in order, their sizes differing by at most one (the
    first parts the larger): device i settles drops ``parts[i]``, and the results concatenated in device order are
    in the drops' order."""
    if n_devices < 1:
        raise ValueError(f"n_devices must be >= 1, got {n_devices}")
    size, extra = divmod(n_drops, n_devices)
    bounds = [0]
    for i in range(n_devices):
        bounds.append(bounds[-1] + size + (i < extra))
    return [slice(a, b) for a, b in itertools.pairwise(bounds)]


def queue_size(n_poses: int, queue: int | None) -> int:
    """Drops per queue for a call of ``n_poses`` drops: ``queue``, or (None) all of them in one queue.

    Raises:
      ValueError: ``queue`` below 1.
    """
    if queue is not None and queue < 1:
        raise ValueError(f"queue must be >= 1, got {queue}")
    return queue or max(1, n_poses)


def queues(poses: np.ndarray, size: int) -> Iterator[tuple[np.ndarray, int]]:
    """A call's drops (N, 7; checked by :func:`sim.drops.check_poses`), ``size`` at a time: (rows (size, 7), how
    many are drops); the last queue's other rows are :data:`PAD_POSE`. One empty queue for no drops."""
    for start in range(0, max(1, len(poses)), size):
        chunk = poses[start : start + size]
        k = len(chunk)
        yield (np.concatenate([chunk, np.tile(PAD_POSE, (size - k, 1))]) if k < size else chunk), k
