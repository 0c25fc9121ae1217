"""Settles/s of a batched settle engine (MJX or MuJoCo Warp) against MuJoCo C in a warmed process pool, and what
both benchmarks of settling (this and :mod:`rb.bench.candidates`) share: engines on one physics and pools warmed
before timing.

Every engine settles with the batched engines' physics (:func:`sim.drops.batched_config`), so that the engines are
compared on the same drops and the same world.
"""

import os
import time

from rb.bench.registry import progress


def _pool_worker_ready(barrier) -> None:
    """Pool initializer: import MuJoCo, then wait until every worker has (so none joins timed work late)."""
    import mujoco  # noqa: F401

    barrier.wait()


def warm_pool(workers: int, class_name: str, pose):
    """A spawned pool of ``workers`` MuJoCo C processes, started, imported and warmed on one drop of ``class_name``
    each (untimed: that takes seconds, longer than the timed work of a benchmark)."""
    from multiprocessing import get_context

    from rbcore.process_pool import spawn_pool
    from sim import drops

    ctx = get_context("spawn")
    barrier = ctx.Barrier(workers)
    pool = spawn_pool(workers, _pool_worker_ready, (barrier,))
    list(pool.map(drops.settle_c, [class_name] * workers, [pose[None]] * workers))
    return pool


BATCHED = ("mjx", "warp")  # the batched settle engines a benchmark can time (sim.settle_engines)


def engine_config(name: str, chunks: int = 1, batch: int = 1, queue: int = 1, devices: int = 1):
    """A settle engine config (:func:`sim.settle_engines.default_config`); every engine with the batched engines'
    physics (:func:`sim.drops.batched_config`), so that MuJoCo C settles what the MJX, Warp and planar engines do;
    ``batch`` (per device), ``queue`` and ``devices`` (0: all local ones) for the batched engines."""
    from sim import drops, settle_engines

    c = settle_engines.default_config()
    c.name, c.physics, c.chunks, c.devices = name, drops.batched_config(), chunks, devices
    c.mjx.batch, c.mjx.queue = batch, queue
    c.warp.batch, c.warp.queue = batch, queue
    return c


def batched_engine(name: str, batch: int, queue: int, devices: int = 1):
    """The batched settle engine ``name`` (:data:`BATCHED`) of ``batch`` slots and ``queue`` drops per queue on
    each of ``devices`` local devices (0: all)."""
    from sim import settle_engines

    engine = settle_engines.make_engine(engine_config(name, batch=batch, queue=queue, devices=devices))
    assert isinstance(engine, settle_engines.MjxEngine | settle_engines.WarpEngine)
    return engine


def _devices(engine) -> tuple[list[str], str]:
    """(devices, card) of a batched engine: its devices' names, and what the first is (the GPU's name, or the
    CPU)."""
    from sim import settle_engines

    if isinstance(engine, settle_engines.WarpEngine):
        from sim import settle_warp

        return [str(d) for d in engine.devices], settle_warp.card(engine.device)
    d = engine.devices[0]
    return [str(x) for x in engine.devices], str(
        d.device_kind
    ) if d.platform == "gpu" else f"CPU ({os.cpu_count()} cores)"


def bench_settle(
    n: int,
    batch: int,
    classes: list[str] | None,
    workers: int | None,
    engine: str = "mjx",
    c_drops: int | None = None,
    devices: int = 0,
) -> dict:
    """Settles/s of a batched engine per class (``n`` drops, ``batch`` slots on each of ``devices`` local
    devices, 0: all) and of MuJoCo C in a process pool, and their resting-face agreement on the first ``c_drops``
    drops (None: 200 per worker).

    ``classes``: None for the target classes. Besides the per-class figures, ``records`` holds one record per
    engine and class: engine, class, card, drops, devices, slots_per_device, slots (all devices'),
    settles_per_s, face_agreement (with MuJoCo C).
    """
    import numpy as np

    from rbcore.errors import ConfigError, unknown
    from sim import drops, objects, settle_engines

    if engine not in BATCHED:
        raise ConfigError(unknown("batched settle engine", engine, BATCHED))
    workers = workers or os.cpu_count() or 1
    n_c = min(n, c_drops if c_drops is not None else 200 * workers)
    out: dict[str, dict] = {}
    records: list[dict] = []
    batched = batched_engine(engine, batch, max(1, n), devices)
    names, card = _devices(batched)
    n_devices = len(names)
    queue = max(1, -(-n // n_devices))  # each device's part of the drops in one queue
    for name in classes or objects.TARGET_CLASSES:
        poses = drops.random_drop_poses(name, n, np.random.default_rng(0))
        compile_s = batched.for_class(name).compile(queue)
        t = time.perf_counter()
        r = batched.for_class(name).settle(poses, queue=queue)
        batched_s = time.perf_counter() - t
        with warm_pool(workers, name, poses[0]) as pool:
            c_engine = settle_engines.make_engine(engine_config("c", chunks=workers), executor=pool)
            t = time.perf_counter()
            ref = c_engine.settle(name, poses[:n_c])
            c_s = time.perf_counter() - t
        agreement = round(float(np.mean(drops.resting_face(r.poses[:n_c]) == drops.resting_face(ref.poses))), 4)
        rate = round(n / batched_s, 1)
        out[name] = {
            f"{engine}_compile_s": round(compile_s, 1),
            f"{engine}_settles_per_s": rate,
            f"{engine}_timeout_fraction": round(float(r.timed_out.mean()), 4),
            f"{engine}_mean_time_to_rest_s": round(float(r.time_to_rest.mean()), 3),
            "c_pool_settles_per_s": round(n_c / c_s, 1),
            f"face_agreement_{engine}_vs_c": agreement,
            f"{engine}_stages": [
                [x.slots, x.busy_at_start, round(x.seconds, 3)] for x in batched.for_class(name).stage_log
            ],
        }
        records.append(
            {
                "engine": engine,
                "class": name,
                "card": card,
                "drops": n,
                "devices": n_devices,
                "slots_per_device": batch,
                "slots": batch * n_devices,
                "settles_per_s": rate,
                "face_agreement": agreement,
            }
        )
        progress(name, out[name])
    return {
        "engine": engine,
        "device": names[0],
        "devices": names,
        "card": card,
        "n": n,
        "batch": batch,
        "c_workers": workers,
        "c_drops": n_c,
        "per_class": out,
        "records": records,
    }
