"""Settles/s of the MJX engine under drop-physics variants, and how often each agrees with the default physics.

Each variant overrides fields of :func:`sim.drops.batched_config` (``timestep``, ``cone``, ``impratio``,
``iterations``, ``ls_iterations``, ``max_contact_points``, ``collision``). Per class, the same ``--n`` drops
(:func:`sim.drops.random_drop_poses`, seed 0) are settled by MJX with each variant; the first ``200 x workers``
are also settled once by MuJoCo C with the default physics (or ``--reference``'s overrides) in a process pool,
and each variant's resting faces are compared with those (the labels' physics). Prints one JSON object per
(class, variant) as it goes.
With ``--step-cost K``, it instead times K MJX steps of ``--batch`` drops in contact with the table (after 100 steps
of falling): env-steps/s per variant, without the settle test or refills.

Usage::

  python benchmarks/bench_settle_sweep.py --n 40960 --batch 16384 --classes 003_cracker_box \\
      --variant it8:iterations=8,ls_iterations=8 --variant dt5:timestep=0.005,iterations=8,ls_iterations=8
"""

import argparse
import functools
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

from rb.config import apply_overrides
from sim import drops, settle_mjx


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``name:key=value,key=value`` -> (name, ["key=value", ...])."""
    name, _, body = text.partition(":")
    return name, [item for item in body.split(",") if item]


def step_cost(name: str, config, batch: int, steps: int) -> float:
    """MJX env-steps/s of ``batch`` drops of ``name`` stepped ``steps`` times in contact (after 100 falling steps)."""
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40960)
    ap.add_argument("--batch", type=int, default=16384)
    ap.add_argument("--classes", nargs="+", default=["003_cracker_box"])
    ap.add_argument("--variant", action="append", default=[], help="name:key=value,... (repeatable)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", default=None, help="also write all results to this file")
    ap.add_argument("--reference", default="", help="key=value,... overrides of the MuJoCo C reference physics")
    ap.add_argument("--step-cost", type=int, default=0, help="time this many steps per variant instead of settling")
    ap.add_argument("--tail-shrink", type=int, default=None, help="SettleEngine tail_shrink (1: no tail stages)")
    ap.add_argument("--min-tail-batch", type=int, default=512, help="SettleEngine min_tail_batch")
    args = ap.parse_args()
    import jax

    variants = [parse_variant(v) for v in args.variant] or [("default", [])]
    _, ref_overrides = parse_variant(f"reference:{args.reference}")
    ref_config = apply_overrides(drops.batched_config(), ref_overrides)
    results = {
        "device": str(jax.devices()[0]),
        "n": args.n,
        "batch": args.batch,
        "reference": ref_overrides,
        "runs": [],
    }
    if args.step_cost:
        for name in args.classes:
            for vname, overrides in variants:
                rate = step_cost(name, apply_overrides(drops.batched_config(), overrides), args.batch, args.step_cost)
                row = {"class": name, "variant": vname, "overrides": overrides, "env_steps_per_s": round(rate, 1)}
                results["runs"].append(row)
                print(json.dumps(row), flush=True)
        args.classes = []
    for name in args.classes:
        poses = drops.random_drop_poses(name, args.n, np.random.default_rng(0))
        n_c = min(args.n, 200 * args.workers)
        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
            chunks = np.array_split(poses[:n_c], args.workers)
            ref = list(pool.map(functools.partial(drops.settle_c, name, config=ref_config), chunks))
        faces_c = np.concatenate([drops.resting_face(r.poses) for r in ref])
        for vname, overrides in variants:
            config = apply_overrides(drops.batched_config(), overrides)
            tail = {"min_tail_batch": args.min_tail_batch}
            if args.tail_shrink is not None:
                tail["tail_shrink"] = args.tail_shrink
            engine = settle_mjx.SettleEngine(name, batch=args.batch, config=config, **tail)
            compile_s = engine.compile(args.n)
            t = time.perf_counter()
            r = engine.settle(poses)
            seconds = time.perf_counter() - t
            row = {
                "class": name,
                "variant": vname,
                "overrides": overrides,
                "compile_s": round(compile_s, 1),
                "settles_per_s": round(args.n / seconds, 1),
                "timeout_fraction": round(float(r.timed_out.mean()), 4),
                "left_table_fraction": round(float(r.left_table.mean()), 4),
                "mean_time_to_rest_s": round(float(r.time_to_rest.mean()), 3),
                "face_agreement_vs_c_reference": round(float(np.mean(drops.resting_face(r.poses[:n_c]) == faces_c)), 4),
                "stages": [[x.slots, x.busy_at_start, round(x.seconds, 3)] for x in engine.stage_log],
            }
            results["runs"].append(row)
            print(json.dumps(row), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
