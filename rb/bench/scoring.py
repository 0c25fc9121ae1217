"""Learned scoring benchmarks: scorer latency and training speed, and the selection's scoring time on real tasks.

The learned method's planning time is dominated by scoring thousands of candidates per task; these time the scorers
alone (random or exported weights) and the whole selection as the pipeline calls it.
"""

import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rb.config import load_config, shipped_config

if TYPE_CHECKING:
    from sim.grippers import GripperSpec


_LATENCY_SIZES = {"pickable": (40_960, "pickable_40960"), "reorientable": (32 * 1000, "reorientable_32x1000")}


def scorer_latency(scorer, repeats: int = 5, seed: int = 0) -> dict:
    """Latency (ms, median of ``repeats`` after a warm-up) of one scene's candidates on a loaded scorer.

    Pickable: 40,960 candidates; reorientable: 32 grasps x 1,000 candidates; random poses and grasps in the
    workspace, a random heightmap. Each timed call is the planner's: the ConvNet pass (``encode_scene_ms``), then
    the MLP pass over the candidates (``score_only_ms``); ``total_ms`` is the median of their sums. The three come
    from the same calls, so the total is never below a part: timed in separate loops, the MLP alone came out above
    the whole on a busy CPU, the ConvNet's share being smaller than the noise between loops.
    """
    import jax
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

    def one_call() -> tuple[float, float]:
        t = time.perf_counter()
        emb = jax.block_until_ready(scorer.encode_scene(heightmap))
        encoded = time.perf_counter()
        scorer.score(emb, 0, init, cand, gp, ga)  # returns numpy arrays: the device work is done
        return encoded - t, time.perf_counter() - encoded

    one_call()  # compile and warm up
    times = np.array([one_call() for _ in range(repeats)])
    return {
        "candidates": n,
        "total_ms": round(1e3 * float(np.median(times.sum(axis=1))), 2),
        "encode_scene_ms": round(1e3 * float(np.median(times[:, 0])), 2),
        "score_only_ms": round(1e3 * float(np.median(times[:, 1])), 2),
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


def bench_scorer(config, batch: int, scorers: list[str] | None) -> dict:
    """Latency of the exported ``scorers`` folders where given (:func:`bench_scorer_dirs`), else latency and
    training speed of ``config.model`` (:func:`bench_scorer_training`)."""
    return bench_scorer_dirs(scorers) if scorers else bench_scorer_training(config, batch)


def bench_scorer_training(config, batch: int, repeats: int = 5) -> dict:
    """Scorer latency on the default JAX device, and training samples/s on synthetic data.

    Latency (:func:`scorer_latency`) of randomly initialised weights of ``config.model`` (exported and re-loaded,
    the planner's path). Training: jitted steps of batch ``batch`` on a synthetic dataset (data loading included).
    """
    import jax
    import numpy as np

    from learn import export, synthetic, train
    from learn.scorer import Scorer
    from rbcore.dataset_loader import ShardDataset

    out: dict[str, object] = {"device": str(jax.devices()[0]), "model": config.model.to_dict()}
    with tempfile.TemporaryDirectory() as tmp:
        for kind, (_, label) in _LATENCY_SIZES.items():
            seeds = {"train": list(range(4)), "val": [100]}
            data = synthetic.write_synthetic(Path(tmp) / f"data_{kind}", kind, seeds, samples_per_unit=max(batch, 32))
            c = load_config(shipped_config(kind))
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


def bench_selection(n: int, gripper: "GripperSpec", cores: int | None, repeats: int = 3) -> dict:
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

    from plan.planning_scene import pile_heightmap
    from rb import pipeline, selection
    from rb.eval_tasks import FIRST_EVAL_PILE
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
        rows.append(
            {
                "task": f"{k}:{t.face}",
                "candidates": len(first.all_poses),
                "widened": first.widened,
                "scoring_s": float(np.median(times)),
            }
        )
    return {
        "gripper": gripper.name,
        "cores": len(os.sched_getaffinity(0)),
        "n_goal_grasps": int(sc.n_goal_grasps),
        "top_pickable": int(sc.top_pickable),
        "rank": str(sc.rank),
        "widen_pickable": int(sc.widen_pickable),
        "tasks_widened": sum(bool(r["widened"]) for r in rows),
        "n_pick_grasps": int(sc.n_pick_grasps),
        "tasks": len(rows),
        "scoring_s_median": round(float(np.median(scoring)), 4) if scoring else None,
        "scoring_s_max": round(float(np.max(scoring)), 4) if scoring else None,
        "per_task": rows,
    }
