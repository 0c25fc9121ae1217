"""Settles/s of a batched engine (MJX, or MuJoCo Warp with ``--engine warp``) under drop-physics variants, and how
often each agrees with the default physics.

Each variant overrides fields of :func:`sim.drops.batched_config` (``timestep``, ``cone``, ``impratio``,
``iterations``, ``ls_iterations``, ``max_contact_points``, ``collision``). Per class, the same ``--n`` drops
(:func:`sim.drops.random_drop_poses`, seed 0) are settled by the engine with each variant; the first ``200 x workers``
are also settled once by MuJoCo C with the default physics (or ``--reference``'s overrides) in a process pool,
and each variant's resting faces are compared with those (the labels' physics). Prints one JSON object per
(class, variant) as it goes.
With ``--step-cost K``, it instead times K MJX steps of ``--batch`` drops in contact with the table (after 100 steps
of falling): env-steps/s per variant, without the settle test or refills.

Variants are ``--variant name:key=value,...`` (repeatable; ``default:`` for the default physics), e.g. ``rb bench
settle-sweep --classes 003_cracker_box --variant it8:iterations=8,ls_iterations=8``.
"""

import functools
import json
import os
import time
from typing import Any

from rb.bench.registry import progress
from rb.config import apply_overrides


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``name:key=value,key=value`` -> (name, ["key=value", ...])."""
    name, _, body = text.partition(":")
    return name, [item for item in body.split(",") if item]


def env_steps_per_s(name: str, config, batch: int, steps: int) -> float:
    """MJX env-steps/s of ``batch`` drops of ``name`` stepped ``steps`` times in contact (after 100 falling steps)."""
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from sim import drops
    from sim.mjx_import import mjx

    world = drops.drop_world(name, config)
    m = world.model
    mx = mjx.put_model(m)
    d0 = mjx.put_data(m, mujoco.MjData(m))
    adr = int(world.object_qpos_adr[0])
    poses = jnp.asarray(drops.random_drop_poses(name, batch, np.random.default_rng(0)), d0.qpos.dtype)
    data = jax.vmap(lambda p: d0.replace(qpos=d0.qpos.at[adr : adr + 7].set(p)))(poses)
    run = jax.jit(jax.vmap(lambda d, n: jax.lax.fori_loop(0, n, lambda _, x: mjx.step(mx, x), d), (0, None)))
    data = jax.block_until_ready(run(data, 100))
    t = time.perf_counter()
    jax.block_until_ready(run(data, steps))
    return batch * steps / (time.perf_counter() - t)


def bench_settle_sweep(
    n: int,
    batch: int,
    classes: list[str],
    variant: list[str],
    workers: int | None,
    reference: str,
    step_cost: int,
    tail_shrink: int | None,
    min_tail_batch: int,
    engine: str = "mjx",
) -> dict:
    """Per class and variant: settles/s of a batched engine (``engine``: MJX or MuJoCo Warp) and its resting-face
    agreement with the MuJoCo C reference (``n`` drops, ``batch`` slots; the engine's ``tail_shrink`` and
    ``min_tail_batch``); with ``step_cost`` > 0, MJX env-steps/s of that many steps per variant instead
    (:func:`env_steps_per_s`). ``workers``: the reference's processes (None: all cores)."""
    import numpy as np

    from rb.bench.settle import BATCHED
    from rbcore.errors import ConfigError, unknown
    from rbcore.process_pool import spawn_pool
    from sim import drops

    if engine not in BATCHED:
        raise ConfigError(unknown("batched settle engine", engine, BATCHED))
    if step_cost and engine != "mjx":
        raise ConfigError("--step-cost times MJX steps; it takes no --engine other than mjx")
    batched_module: Any
    if engine == "warp":
        from sim import settle_warp as batched_module

        device = str(batched_module.warp_device())
    else:
        import jax

        from sim import settle_mjx as batched_module

        device = str(jax.devices()[0])
    workers = workers or os.cpu_count() or 1
    variants = [parse_variant(v) for v in variant] or [("default", [])]
    _, ref_overrides = parse_variant(f"reference:{reference}")
    ref_config = apply_overrides(drops.batched_config(), ref_overrides)
    results: dict = {
        "engine": engine,
        "device": device,
        "n": n,
        "batch": batch,
        "reference": ref_overrides,
        "runs": [],
    }
    if step_cost:
        for name in classes:
            for vname, overrides in variants:
                rate = env_steps_per_s(name, apply_overrides(drops.batched_config(), overrides), batch, step_cost)
                row = {"class": name, "variant": vname, "overrides": overrides, "env_steps_per_s": round(rate, 1)}
                results["runs"].append(row)
                progress(json.dumps(row))
        return results
    for name in classes:
        poses = drops.random_drop_poses(name, n, np.random.default_rng(0))
        n_c = min(n, 200 * workers)
        with spawn_pool(workers) as pool:
            chunks = np.array_split(poses[:n_c], workers)
            ref = list(pool.map(functools.partial(drops.settle_c, name, config=ref_config), chunks))
        faces_c = np.concatenate([drops.resting_face(r.poses) for r in ref])
        for vname, overrides in variants:
            config = apply_overrides(drops.batched_config(), overrides)
            tail: dict[str, int] = {"min_tail_batch": min_tail_batch}
            if tail_shrink is not None:
                tail["tail_shrink"] = tail_shrink
            batched = batched_module.SettleEngine(name, batch=batch, config=config, **tail)  # type: ignore[arg-type]
            compile_s = batched.compile(n)
            t = time.perf_counter()
            r = batched.settle(poses)
            seconds = time.perf_counter() - t
            row = {
                "class": name,
                "variant": vname,
                "overrides": overrides,
                "compile_s": round(compile_s, 1),
                "settles_per_s": round(n / seconds, 1),
                "timeout_fraction": round(float(r.timed_out.mean()), 4),
                "left_table_fraction": round(float(r.left_table.mean()), 4),
                "mean_time_to_rest_s": round(float(r.time_to_rest.mean()), 3),
                "face_agreement_vs_c_reference": round(float(np.mean(drops.resting_face(r.poses[:n_c]) == faces_c)), 4),
                "stages": [[x.slots, x.busy_at_start, round(x.seconds, 3)] for x in batched.stage_log],
            }
            results["runs"].append(row)
            progress(json.dumps(row))
    return results
