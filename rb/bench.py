"""Benchmarks behind ``rb bench``; each returns a JSON-ready dict with the machine it ran on.

Figures are recorded in docs/BENCHMARKS.md with the card, command and date. Nothing here asserts a timing.
"""

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rb.config import apply_overrides, load_config


def _machine() -> dict:
    info: dict[str, object] = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    try:
        import jax

        info["jax_devices"] = [str(d) for d in jax.devices()]
    except Exception as e:  # benchmarks still run without JAX
        info["jax_devices"] = f"unavailable: {e}"
    return info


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
    t = time.perf_counter()
    sim = pile_mjx.MjxPileSimulator(classes, config)
    compile_s = sim.compile(batch)
    print(f"piles-mjx: compiled for batch {batch} in {compile_s:.1f} s", flush=True)
    sim.simulate_batch(list(range(batch)))
    first = time.perf_counter() - t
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


def _pool_worker_ready(barrier) -> None:
    """Pool initializer: import MuJoCo, then wait until every worker has (so none joins timed work late)."""
    import mujoco  # noqa: F401

    barrier.wait()


def _warm_pool(workers: int, class_name: str, pose):
    """A spawned pool of ``workers`` MuJoCo C processes, started, imported and warmed on one drop of ``class_name``
    each (untimed: that takes seconds, longer than the timed work of a benchmark)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from sim import drops

    ctx = get_context("spawn")
    barrier = ctx.Barrier(workers)
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_worker_ready, initargs=(barrier,))
    list(pool.map(drops.settle_c, [class_name] * workers, [pose[None]] * workers))
    return pool


def _engine_config(name: str, chunks: int = 1, batch: int = 1, queue: int = 1):
    """A settle engine config (:func:`sim.settle_engines.default_config`); every engine with the batched engines'
    physics (:func:`sim.drops.batched_config`), so that MuJoCo C settles what the MJX and planar engines do."""
    from sim import drops, settle_engines

    c = settle_engines.default_config()
    c.name, c.physics, c.chunks = name, drops.batched_config(), chunks
    c.mjx.batch, c.mjx.queue = batch, queue
    return c


def _mjx_engine(batch: int, queue: int):
    """The MJX settle engine of ``batch`` slots and ``queue`` drops per compiled call."""
    from sim import settle_engines

    engine = settle_engines.make_engine(_engine_config("mjx", batch=batch, queue=queue))
    assert isinstance(engine, settle_engines.MjxEngine)
    return engine


def bench_settle(n: int, batch: int, classes: list[str], workers: int | None) -> dict:
    """Settles/s of the MJX engine per class (``n`` drops, ``batch`` slots) and of MuJoCo C in a process pool."""
    import jax
    import numpy as np

    from sim import drops, settle_engines

    workers = workers or os.cpu_count() or 1
    out: dict[str, dict] = {}
    engine = _mjx_engine(batch, max(1, n))
    for name in classes:
        poses = drops.random_drop_poses(name, n, np.random.default_rng(0))
        compile_s = engine.for_class(name).compile(max(1, n))
        t = time.perf_counter()
        r = engine.settle(name, poses)
        mjx_s = time.perf_counter() - t
        n_c = min(n, 200 * workers)
        with _warm_pool(workers, name, poses[0]) as pool:
            c_engine = settle_engines.make_engine(_engine_config("c", chunks=workers), executor=pool)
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
        print(name, out[name], flush=True)
    return {"device": str(jax.devices()[0]), "n": n, "batch": batch, "c_workers": workers, "per_class": out}


def bench_candidates(
    n_piles: int, classes: list[str], workers: int | None, check: int, mjx_batch: int, pile_dir: str | None
) -> dict:
    """Labelling a pile's reorientation candidates by settling: through planar groups (:mod:`sim.planar`, MuJoCo
    C) against direct simulation of each candidate.

    Per pile (seeds 0..``n_piles``-1, from ``pile_dir`` or simulated) and class: the paper's Euler candidates and
    as many uniform SO(3) ones beside the pile (:func:`plan.candidates.reorientation_candidates`), the pile's target
    left out of the heightmap. Planar settling is timed in one process and in a warmed pool of ``workers``; ``check``
    random candidates per pile and mode are also simulated directly with MuJoCo C in the pool (direct settles/s;
    flags compared on all of them, resting faces and positions on those settled in both); with ``mjx_batch`` > 0
    every Euler candidate is also settled directly by the MJX engine (faces compared with the planar results).
    """
    import jax
    import numpy as np

    from plan import candidates as cand_lib
    from plan.collision import pile_heightmap
    from rbcore.errors import ConfigError
    from sim import drops, settle_engines, task

    if n_piles < 1 or check < 1 or mjx_batch < 0:
        raise ConfigError(f"need --n >= 1 piles, --check >= 1, --mjx-batch >= 0; got {n_piles}, {check}, {mjx_batch}")
    workers = workers or os.cpu_count() or 1
    rng = np.random.default_rng(0)
    scenes = []
    for seed in range(n_piles):
        ts = task.build_task_scene(task.Task(seed, "front"), "i_shape", pile_dir=Path(pile_dir) if pile_dir else None)
        scenes.append((seed, pile_heightmap(ts.world, ts.new_data(), exclude=(ts.target,))))
    out: dict[str, dict] = {}
    for name in classes:
        rows: dict[str, list] = {"euler": [], "uniform": []}
        engine = _mjx_engine(mjx_batch, 40_960) if mjx_batch > 0 else None
        if engine is not None:
            engine.for_class(name).compile(40_960)  # every pile's Euler candidates go through this program (untimed)
        with _warm_pool(workers, name, drops.random_drop_poses(name, 1, rng)[0]) as pool:
            alone = settle_engines.make_engine(_engine_config("planar"))
            assert isinstance(alone, settle_engines.PlanarEngine)
            pooled_engine = settle_engines.make_engine(_engine_config("planar", chunks=workers), executor=pool)
            direct = settle_engines.make_engine(_engine_config("c", chunks=workers), executor=pool)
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
                    print(name, mode, _rounded(row), flush=True)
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


def bench_heightmap(n: int) -> dict:
    """Ray-cast heightmap (128 x 128) and depth camera (320 x 240) times on the default task scene."""
    from sim import raycast, task

    ts = task.build_task_scene(task.Task(1000, "front"), "i_shape")
    m = ts.world.model
    d = ts.new_data()
    times_h, times_d = [], []
    for _ in range(max(1, n)):
        t = time.perf_counter()
        raycast.heightmap(m, d)
        times_h.append(time.perf_counter() - t)
        t = time.perf_counter()
        raycast.depth_camera(m, d, object_bodies=ts.world.object_bodies)
        times_d.append(time.perf_counter() - t)
    return {
        "heightmap_128x128_ms_median": round(1e3 * statistics.median(times_h), 2),
        "depth_320x240_ms_median": round(1e3 * statistics.median(times_d), 2),
        "repetitions": len(times_h),
    }


def bench_assets() -> dict:
    """Rebuilds every YCB class into a temporary folder; seconds per class and in all."""
    from sim import assets_build

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        reports = assets_build.build_ycb(None, Path(tmp), log=lambda _: None)
        total = time.perf_counter() - t
    return {
        "total_s": round(total, 1),
        "per_class": {
            r.name: {"s": round(r.seconds, 1), "hulls": r.n_hulls, "max_vertices": r.max_hull_vertices} for r in reports
        },
    }


def _time_ms(fn, repeats: int) -> float:
    fn()  # compile and warm up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return round(1e3 * statistics.median(times), 2)


_LATENCY_SIZES = {"pickable": (40_960, "pickable_40960"), "reorientable": (32 * 1000, "reorientable_32x1000")}


def scorer_latency(scorer, repeats: int = 5, seed: int = 0) -> dict:
    """Latency (ms, median of ``repeats`` after a warm-up) of one scene's candidates on a loaded scorer.

    Pickable: 40,960 candidates; reorientable: 32 grasps x 1,000 candidates; random poses and grasps in the
    workspace, a random heightmap. Returns total (ConvNet + MLP), ConvNet-only and MLP-only times.
    """
    import numpy as np

    from rbcore.geometry import random_quat
    from rbcore.world import HEIGHTMAP_SHAPE, PILE_CENTER_XY

    rng = np.random.default_rng(seed)
    heightmap = rng.uniform(0, 0.1, HEIGHTMAP_SHAPE).astype(np.float32)
    init = np.array([*PILE_CENTER_XY, 0.05, 1, 0, 0, 0], np.float32)
    n, _ = _LATENCY_SIZES[scorer.kind]
    pos = rng.uniform([0.3, -0.2, 0.05], [0.7, 0.2, 0.35], (n, 3))
    cand = np.concatenate([pos, random_quat(rng, n)], -1).astype(np.float32)
    gp = rng.uniform(-0.05, 0.05, (n, 3)).astype(np.float32)
    ga = np.tile(np.array([0, 0, 1], np.float32), (n, 1))
    emb = scorer.encode_scene(heightmap)
    return {
        "candidates": n,
        "total_ms": _time_ms(lambda: scorer.score(heightmap, 0, init, cand, gp, ga), repeats),
        "encode_scene_ms": _time_ms(lambda: np.asarray(scorer.encode_scene(heightmap)), repeats),
        "score_only_ms": _time_ms(lambda: scorer.score(emb, 0, init, cand, gp, ga), repeats),
    }


def bench_scorer_dirs(dirs: list[str]) -> dict:
    """Latency of exported scorers (folders with scorer.json + weights.msgpack), e.g. the shipped defaults."""
    import jax

    from learn.scorer import Scorer

    out: dict[str, object] = {"device": str(jax.devices()[0])}
    for d in dirs:
        scorer = Scorer.load(d)
        out[d] = {"kind": scorer.kind, **scorer_latency(scorer)}
    return out


def bench_scorer(config, batch: int, repeats: int = 5) -> dict:
    """Scorer latency on the default JAX device, and training samples/s on synthetic data.

    Latency (:func:`scorer_latency`) of randomly initialised weights of ``config.model`` (exported and re-loaded,
    the planner's path). Training: jitted steps of batch ``batch`` on a synthetic dataset (data loading included).
    """
    import jax
    import numpy as np

    from learn import export, synthetic, train
    from learn.scorer import Scorer
    from rbcore.dataset import ShardDataset

    out: dict[str, object] = {"device": str(jax.devices()[0]), "model": config.model.to_dict()}
    with tempfile.TemporaryDirectory() as tmp:
        for kind, (_, label) in _LATENCY_SIZES.items():
            seeds = {"train": list(range(4)), "val": [100]}
            data = synthetic.write_synthetic(Path(tmp) / f"data_{kind}", kind, seeds, samples_per_unit=max(batch, 32))
            c = apply_overrides(load_config(f"configs/{kind}.py"), [])
            c.model = config.model
            c.data_dir, c.batch_size, c.num_epochs, c.eval_batch_size = str(data), batch, 1, 256
            t = time.perf_counter()
            train.train_and_evaluate(c, Path(tmp) / f"work_{kind}", log=lambda _: None)
            first_s = time.perf_counter() - t
            export.export(Path(tmp) / f"work_{kind}", Path(tmp) / f"scorer_{kind}")
            latency = scorer_latency(Scorer.load(Path(tmp) / f"scorer_{kind}"), repeats)
            out[label] = {k: v for k, v in latency.items() if k != "candidates"}
            spec = train.model_spec(c, len(synthetic.CLASSES))
            tx, train_step, _ = train.make_steps(spec, float(c.learning_rate), float(c.length_loss_weight))
            params = train.init_params(spec, jax.random.key(0))
            state = train.TrainState(step=jax.numpy.array(0, jax.numpy.int32), params=params, opt_state=tx.init(params))
            loader = ShardDataset(data, "train", batch, rng=np.random.default_rng(0), drop_remainder=True)
            n_steps, loss = 0, None
            t = time.perf_counter()
            while n_steps < 20:
                for b in loader:
                    state, loss = train_step(state, train.batch_inputs(b), train.batch_targets(b, kind))
                    n_steps += 1
            jax.block_until_ready(loss)
            out[f"train_{kind}"] = {
                "batch": batch,
                "first_epoch_s_incl_compile": round(first_s, 2),
                "steps": n_steps,
                "samples_per_s": round(n_steps * batch / (time.perf_counter() - t), 1),
            }
    return out


def bench_selection(n: int, gripper: str, cores: int | None, repeats: int = 3) -> dict:
    """The learned selection's scoring time on real evaluation tasks, as the pipeline calls it.

    Tasks are those of ``rb eval`` (task seeds 0..n-1, faces in turn, evaluation piles simulated); each task's
    selection runs ``repeats`` times after a first (compiling) call and its median scoring time is kept.

    Args:
      n: Tasks.
      gripper: Gripper (its scorers).
      cores: Pin the process to this many CPU cores before JAX starts (None: leave it). JAX then sizes its thread
        pool to them, so ``cores=1`` times one core.
      repeats: Timed calls per task.
    """
    from rbcore.errors import ConfigError

    if cores is not None:
        if "jax" in sys.modules:
            raise ConfigError("--cores must be set before JAX starts; run the selection benchmark on its own")
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: int(cores)])
    import numpy as np
    from tqdm import tqdm

    from plan.collision import pile_heightmap
    from rb import pipeline, selection
    from rb.evaluation import FIRST_EVAL_PILE
    from sim import pile as pile_lib
    from sim import raycast, shelf, task

    c = pipeline.default_config()
    sc = c.methods.reorientbot
    rows: list[dict[str, object]] = []
    scoring: list[float] = []
    for k in tqdm(range(n), desc="selection", unit="task"):
        pile_seed = FIRST_EVAL_PILE + k
        p = pile_lib.simulate_pile(pile_seed)
        target = task.choose_target(p, task.Task(pile_seed, shelf.FACES[0]))
        t = task.Task(pile_seed, shelf.FACES[k % len(shelf.FACES)], target)
        ts = task.build_task_scene(t, gripper, pile=p)
        d = ts.new_data(pipeline.start_configuration(gripper, c))
        rng = np.random.default_rng(k)
        goal = pipeline.goal_grasps(ts, d, rng, c.grasps)
        picks = pipeline.pick_grasps(ts, d, rng, c.grasps)
        args = (
            gripper,
            ts.target_class,
            raycast.heightmap(ts.world.model, d),
            pile_heightmap(ts.world, d, exclude=(ts.target,)),
            ts.world.object_poses(d)[ts.target],
            goal,
            picks,
        )
        first = selection.select(*args, np.random.default_rng(0), sc)
        if first is None:
            continue
        times = []
        for _ in range(repeats):
            again = selection.select(*args, np.random.default_rng(0), sc)
            assert again is not None  # seeded: as the first call
            times.append(again.scoring_time)
        scoring.append(float(np.median(times)))
        rows.append({"task": f"{k}:{t.face}", "candidates": len(first.all_poses), "scoring_s": float(np.median(times))})
    return {
        "gripper": gripper,
        "cores": len(os.sched_getaffinity(0)),
        "n_goal_grasps": int(sc.n_goal_grasps),
        "top_pickable": int(sc.top_pickable),
        "n_pick_grasps": int(sc.n_pick_grasps),
        "tasks": len(rows),
        "scoring_s_median": round(float(np.median(scoring)), 4) if scoring else None,
        "scoring_s_max": round(float(np.max(scoring)), 4) if scoring else None,
        "per_task": rows,
    }


def run(what: str, args: argparse.Namespace, overrides: list[str]) -> dict:
    """Runs one benchmark by name."""
    default = "configs/pickable.py" if what == "scorer" else "configs/piles.py"
    config = apply_overrides(load_config(getattr(args, "config", None) or default), overrides)
    if what == "piles":
        result = bench_piles(args.n, args.workers, config)
    elif what == "piles-mjx":
        result = bench_piles_mjx(args.batch, config)
    elif what == "piles-mjx-steps":
        result = bench_piles_mjx_steps(args.batch, args.n, config)
    elif what == "settle":
        from sim import objects

        result = bench_settle(args.n, args.batch, args.classes or list(objects.TARGET_CLASSES), args.workers)
    elif what == "candidates":
        from sim import objects

        classes = args.classes or list(objects.TARGET_CLASSES)
        result = bench_candidates(args.n, classes, args.workers, args.check, args.mjx_batch, args.piles)
    elif what == "heightmap":
        result = bench_heightmap(args.n)
    elif what == "scorer":
        result = bench_scorer_dirs(args.scorers) if args.scorers else bench_scorer(config, args.batch)
    elif what == "selection":
        result = bench_selection(args.n, args.gripper, args.cores)
    else:
        result = bench_assets()
    return {"benchmark": what, "date": time.strftime("%Y-%m-%d"), "machine": _machine(), **result}
