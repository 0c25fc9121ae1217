"""Pile generation benchmarks: MuJoCo C in a process pool against MJX-batched piles of one composition.

``rb generate piles`` runs MuJoCo C per pile; these measure what batching piles on an accelerator would buy.
"""

import os
import statistics
import time

from rb.bench.registry import Stages


def bench_piles(n: int, workers: int | None, config) -> dict:
    """Process-pool pile generation (MuJoCo C): piles/s over ``n`` piles, and single-process piles/s."""
    from sim import pile

    workers = workers or os.cpu_count() or 1
    t = time.perf_counter()
    piles = pile.generate_piles(list(range(n)), config, workers=workers, progress=False)
    pool_s = time.perf_counter() - t
    n1 = max(2, min(n, 8))
    t = time.perf_counter()
    for s in range(n1):
        pile.simulate_pile(10_000 + s, config)
    one_s = time.perf_counter() - t
    return {
        "engine": "mujoco C, process pool",
        "workers": workers,
        "n": n,
        "seconds": round(pool_s, 3),
        "piles_per_s": round(n / pool_s, 3),
        "single_process_piles_per_s": round(n1 / one_s, 3),
        "mean_sim_time_s": round(statistics.mean(p.sim_time for p in piles), 3),
        "unsettled": sum(not p.settled for p in piles),
    }


def bench_piles_mjx_steps(batch: int, n_steps: int, config) -> dict:
    """MJX env-steps/s of the 8-object pile model (composition of seed 0) mid-drop, and its compile time."""
    import jax

    from sim import pile, pile_mjx

    classes = pile.draw(0, config).classes
    sim = pile_mjx.MjxPileSimulator(classes, config)
    compile_s, steps_per_s = sim.step_throughput(batch, n_steps)
    return {
        "engine": "mjx, vmapped pile model, fixed steps",
        "device": str(jax.devices()[0]),
        "classes": list(classes),
        "batch": batch,
        "n_steps": n_steps,
        "compile_s": round(compile_s, 2),
        "env_steps_per_s": round(steps_per_s, 1),
    }


def bench_piles_mjx(batch: int, config) -> dict:
    """MJX-batched piles of one composition (drawn from seed 0): compile time and steady piles/s."""
    import jax

    from sim import pile, pile_mjx

    classes = pile.draw(0, config).classes
    stages = Stages("piles-mjx", 4)
    t = time.perf_counter()
    with stages.stage("model"):
        sim = pile_mjx.MjxPileSimulator(classes, config)
    with stages.stage(f"compile for batch {batch}"):
        compile_s = sim.compile(batch)
    with stages.stage("first batch"):
        sim.simulate_batch(list(range(batch)))
    first = time.perf_counter() - t
    with stages.stage("timed batch"):
        t = time.perf_counter()
        piles = sim.simulate_batch(list(range(batch, 2 * batch)))
        steady = time.perf_counter() - t
    return {
        "engine": "mjx, vmapped over piles of one composition",
        "device": str(jax.devices()[0]),
        "classes": list(classes),
        "batch": batch,
        "compile_s": round(compile_s, 2),
        "first_call_s_incl_compile": round(first, 2),
        "seconds": round(steady, 3),
        "piles_per_s": round(batch / steady, 3),
        "mean_sim_time_s": round(statistics.mean(p.sim_time for p in piles), 3),
        "unsettled": sum(not p.settled for p in piles),
    }
