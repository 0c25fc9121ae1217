"""Settles/s of the MJX settle engine against MuJoCo C in a warmed process pool, and what both benchmarks of
settling (this and :mod:`rb.bench.candidates`) share: engines on one physics and pools warmed before timing.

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


def engine_config(name: str, chunks: int = 1, batch: int = 1, queue: int = 1):
    """A settle engine config (:func:`sim.settle_engines.default_config`); every engine with the batched engines'
    physics (:func:`sim.drops.batched_config`), so that MuJoCo C settles what the MJX and planar engines do."""
    from sim import drops, settle_engines

    c = settle_engines.default_config()
    c.name, c.physics, c.chunks = name, drops.batched_config(), chunks
    c.mjx.batch, c.mjx.queue = batch, queue
    return c


def mjx_engine(batch: int, queue: int):
    """The MJX settle engine of ``batch`` slots and ``queue`` drops per compiled call."""
    from sim import settle_engines

    engine = settle_engines.make_engine(engine_config("mjx", batch=batch, queue=queue))
    assert isinstance(engine, settle_engines.MjxEngine)
    return engine


def bench_settle(n: int, batch: int, classes: list[str] | None, workers: int | None) -> dict:
    """Settles/s of the MJX engine per class (``n`` drops, ``batch`` slots) and of MuJoCo C in a process pool.

    ``classes``: None for the target classes.
    """
    import jax
    import numpy as np

    from sim import drops, objects, settle_engines

    workers = workers or os.cpu_count() or 1
    out: dict[str, dict] = {}
    engine = mjx_engine(batch, max(1, n))
    for name in classes or objects.TARGET_CLASSES:
        poses = drops.random_drop_poses(name, n, np.random.default_rng(0))
        compile_s = engine.for_class(name).compile(max(1, n))
        t = time.perf_counter()
        r = engine.settle(name, poses)
        mjx_s = time.perf_counter() - t
        n_c = min(n, 200 * workers)
        with warm_pool(workers, name, poses[0]) as pool:
            c_engine = settle_engines.make_engine(engine_config("c", chunks=workers), executor=pool)
            t = time.perf_counter()
            ref = c_engine.settle(name, poses[:n_c])
            c_s = time.perf_counter() - t
        faces_c = drops.resting_face(ref.poses)
        out[name] = {
            "mjx_compile_s": round(compile_s, 1),
            "mjx_settles_per_s": round(n / mjx_s, 1),
            "mjx_timeout_fraction": round(float(r.timed_out.mean()), 4),
            "mjx_mean_time_to_rest_s": round(float(r.time_to_rest.mean()), 3),
            "c_pool_settles_per_s": round(n_c / c_s, 1),
            "face_agreement_mjx_vs_c": round(float(np.mean(drops.resting_face(r.poses[:n_c]) == faces_c)), 4),
            "mjx_stages": [[x.slots, x.busy_at_start, round(x.seconds, 3)] for x in engine.for_class(name).stage_log],
        }
        progress(name, out[name])
    return {"device": str(jax.devices()[0]), "n": n, "batch": batch, "c_workers": workers, "per_class": out}
