"""Labelling a pile's reorientation candidates by settling them: planar groups (:mod:`sim.planar`) against
direct simulation of each candidate, in time and in agreement.

The pickable labels settle every candidate of a pile; planar groups settle one candidate per group of releases
equal up to a planar motion, and this benchmark measures what that saves and whether the rests agree.
"""

import os
import time
from pathlib import Path

from rb.bench import settle
from rb.bench.registry import progress


def bench_candidates(
    n_piles: int, classes: list[str] | None, workers: int | None, check: int, mjx_batch: int, pile_dir: str | None
) -> dict:
    """Labelling a pile's reorientation candidates by settling: through planar groups (:mod:`sim.planar`, MuJoCo
    C) against direct simulation of each candidate.

    Per pile (seeds 0..``n_piles``-1, from ``pile_dir`` or simulated) and class: the paper's Euler candidates and
    as many uniform SO(3) ones beside the pile (:func:`plan.candidates.reorientation_candidates`), the pile's target
    left out of the heightmap. Planar settling is timed in one process and in a warmed pool of ``workers``; ``check``
    random candidates per pile and mode are also simulated directly with MuJoCo C in the pool (direct settles/s;
    flags compared on all of them, resting faces and positions on those settled in both); with ``mjx_batch`` > 0
    every Euler candidate is also settled directly by the MJX engine (faces compared with the planar results).
    ``classes``: None for the target classes.
    """
    import jax
    import numpy as np

    from plan import candidates as cand_lib
    from plan.planning_scene import pile_heightmap
    from rbcore.errors import ConfigError
    from sim import drops, objects, settle_engines, task
    from sim.grippers import DEFAULT_GRIPPER

    if n_piles < 1 or check < 1 or mjx_batch < 0:
        raise ConfigError(f"need --n >= 1 piles, --check >= 1, --mjx-batch >= 0; got {n_piles}, {check}, {mjx_batch}")
    workers = workers or os.cpu_count() or 1
    rng = np.random.default_rng(0)
    scenes = []
    for seed in range(n_piles):
        ts = task.build_task_scene(
            task.Task(seed, "front"), DEFAULT_GRIPPER, pile_dir=Path(pile_dir) if pile_dir else None
        )
        scenes.append((seed, pile_heightmap(ts.world, ts.new_data(), exclude=(ts.target,))))
    out: dict[str, dict] = {}
    for name in classes or objects.TARGET_CLASSES:
        rows: dict[str, list] = {"euler": [], "uniform": []}
        engine = settle.batched_engine("mjx", mjx_batch, 40_960) if mjx_batch > 0 else None
        if engine is not None:
            engine.for_class(name).compile(40_960)  # every pile's Euler candidates go through this program (untimed)
        with settle.warm_pool(workers, name, drops.random_drop_poses(name, 1, rng)[0]) as pool:
            alone = settle_engines.make_engine(settle.engine_config("planar"))
            assert isinstance(alone, settle_engines.PlanarEngine)
            pooled_engine = settle_engines.make_engine(settle.engine_config("planar", chunks=workers), executor=pool)
            direct = settle_engines.make_engine(settle.engine_config("c", chunks=workers), executor=pool)
            for seed, hm in scenes:
                for mode in rows:
                    cands = cand_lib.reorientation_candidates(name, hm, mode=mode, rng=np.random.default_rng(seed))
                    if len(cands) == 0:
                        continue
                    t = time.perf_counter()
                    one = alone.settle(name, cands.poses)
                    one_s = time.perf_counter() - t
                    assert alone.classes is not None
                    simulated = len(alone.classes)
                    t = time.perf_counter()
                    pooled = pooled_engine.settle(name, cands.poses)
                    pool_s = time.perf_counter() - t
                    pick = rng.choice(len(cands), min(check, len(cands)), replace=False)
                    t = time.perf_counter()
                    ref = direct.settle(name, cands.poses[pick])
                    direct_s = time.perf_counter() - t
                    got = one[pick]
                    both = got.settled & ref.settled
                    err = np.linalg.norm(got.poses[both, :3] - ref.poses[both, :3], axis=1)
                    row = {
                        "pile": seed,
                        "candidates": len(cands),
                        "simulated": simulated,
                        "planar_s": one_s,
                        "planar_pool_s": pool_s,
                        "same_as_pool": all(
                            np.array_equal(getattr(one, f), getattr(pooled, f))
                            for f in ("poses", "settled", "left_table", "time_to_rest")
                        ),
                        "checked": len(pick),
                        "direct_s": direct_s,
                        "settled_in_both": int(both.sum()),
                        "face_agreement": float(
                            np.mean(drops.resting_face(got.poses[both]) == drops.resting_face(ref.poses[both]))
                        ),
                        "flags_agreement": float(
                            np.mean((got.settled == ref.settled) & (got.left_table == ref.left_table))
                        ),
                        "position_error_median_um": float(1e6 * np.median(err)) if err.size else None,
                        "position_error_max_um": float(1e6 * np.max(err)) if err.size else None,
                        "settled_fraction": float(one.settled.mean()),
                        "left_table_fraction": float(one.left_table.mean()),
                    }
                    if engine is not None and mode == "euler":
                        t = time.perf_counter()
                        m = engine.settle(name, cands.poses)
                        row["mjx_direct_s"] = time.perf_counter() - t
                        ok = m.settled & one.settled
                        row["mjx_face_agreement_vs_planar"] = float(
                            np.mean(drops.resting_face(m.poses[ok]) == drops.resting_face(one.poses[ok]))
                        )
                    rows[mode].append(row)
                    progress(name, mode, _rounded(row))
        out[name] = {mode: _summarise_candidates(r) for mode, r in rows.items() if r} | {"rows": rows}
    return {"device": str(jax.devices()[0]), "piles": n_piles, "c_workers": workers, "per_class": out}


def _summarise_candidates(rows: list[dict]) -> dict:
    """Means over piles of :func:`bench_candidates`' rows; candidates/s = all candidates / all seconds."""
    import numpy as np

    cands = sum(r["candidates"] for r in rows)
    summary = {
        "piles": len(rows),
        "mean_candidates": cands / len(rows),
        "mean_simulated": float(np.mean([r["simulated"] for r in rows])),
        "planar_s_per_pile": float(np.mean([r["planar_s"] for r in rows])),
        "planar_pool_s_per_pile": float(np.mean([r["planar_pool_s"] for r in rows])),
        "planar_candidates_per_s": cands / sum(r["planar_s"] for r in rows),
        "planar_pool_candidates_per_s": cands / sum(r["planar_pool_s"] for r in rows),
        "direct_c_pool_settles_per_s": sum(r["checked"] for r in rows) / sum(r["direct_s"] for r in rows),
        "face_agreement": float(np.mean([r["face_agreement"] for r in rows])),
        "flags_agreement": float(np.mean([r["flags_agreement"] for r in rows])),
        "position_error_max_um": max((r["position_error_max_um"] for r in rows if r["settled_in_both"]), default=None),
    }
    if "mjx_direct_s" in rows[0]:
        summary["mjx_direct_s_per_pile"] = float(np.mean([r["mjx_direct_s"] for r in rows]))
        summary["mjx_face_agreement_vs_planar"] = float(np.mean([r["mjx_face_agreement_vs_planar"] for r in rows]))
    return _rounded(summary)


def _rounded(row: dict) -> dict:
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
