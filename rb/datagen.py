"""Labelled data for the learned scorers, generated unit by unit in a process pool or on a Ray cluster
(``rb generate``; :mod:`rb.executors`).

The units of a config (:func:`units`: pile seed, target slot, goal face) are computed by :mod:`rb.datagen_units`
in the workers, or for a batched settle engine in rounds whose drops this process settles together, and written
whole, in the units' order, by :class:`rbcore.dataset_writer.DatasetWriter` in this process, so a killed run
resumes where it stopped, a resumed run regenerates the units of files found damaged, and the dataset is the same
byte for byte whichever executor and however many workers made it. Piles of ``config.piles`` are read here and
sent to the workers, which need no access to this machine's files.
"""

import os
import time
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path

import numpy as np
from ml_collections import ConfigDict
from tqdm import tqdm

from rb.datagen_units import Unit, empty_samples, pickable_label, pickable_prepare, pickable_unit, reorientable_unit
from rb.executors import Executor, LocalExecutor, Pool
from rbcore import folder_lock
from rbcore.dataset import read_manifest
from rbcore.dataset_writer import DatasetWriter
from rbcore.errors import ConfigError, unknown
from sim import objects, settle_engines, shelf
from sim.collision_models import DEFAULT_COLLISION_MODEL, as_collision_model
from sim.grippers import DEFAULT_GRIPPER, GripperSpec, gripper

SPLIT_FIELDS = ("train_seeds", "val_seeds", "test_seeds")


def default_pickable_config() -> ConfigDict:
    """Where the piles come from, how many units and samples, and the labelling geometry: the labels' test, the
    grasp sampling (its cameras) and the primitives the regrasp checks plan with, so that all of it is part of a
    dataset's identity (its manifest)."""
    from plan import labels, primitives
    from rb import pipeline

    c = ConfigDict()
    c.seed = 0
    c.gripper = DEFAULT_GRIPPER  # a registry name, resolved once by generate()
    c.piles = ""  # a folder from `rb generate piles`; empty: simulate each pile from its seed
    c.train_seeds = (0, 900)  # [start, stop) pile seeds per split, disjoint
    c.val_seeds = (900, 1000)
    c.test_seeds = (1000, 1050)
    c.targets_per_pile = 2  # target-class objects labelled per pile (each with a random goal face)
    c.candidates_per_unit = 32  # 1,050 piles x 2 targets x 32 drops x 2 grasps = 134,400 samples at most
    c.grasps_per_candidate = 2
    # Settling engine of the released candidates (sim.settle_engines.ENGINES), each with its default physics: "c"
    # (MuJoCo C in each worker, the world's physics), "planar" (MuJoCo C in each worker, one drop per planar group,
    # the batched engines' physics), "mjx" (each round's drops batched by class on the default JAX device, e.g.
    # a GPU, in the main process, with the batched engines' physics) or "warp" (the same on MuJoCo Warp's
    # preferred device; pip install 'reorientbot[warp]'); see settle_engine.
    c.settle_engine = "c"
    engines = settle_engines.default_config()
    c.mjx_units_per_round = 256  # units whose drops are settled together (the batched engines: mjx, warp)
    c.mjx_batch = engines.mjx.batch  # MJX slots per class (mjx)
    c.mjx_queue = engines.mjx.queue  # drops per compiled MJX call: one compilation per class serves any count (mjx)
    c.warp_batch = engines.warp.batch  # Warp worlds per class (warp)
    c.warp_queue = engines.warp.queue  # drops per prepared Warp queue (warp)
    # Local devices each round's drops are split over (mjx: JAX devices, warp: CUDA GPUs), each running the batch;
    # 0: all of them. The labels are the same on any count.
    c.settle_devices = engines.devices
    c.shard_size = 4096
    # The robot's collision model in the labels' scenes (sim.collision_models), as the pipeline's robot_collision:
    # labels predict execution only in the world the planner plans and executes in.
    c.robot_collision = DEFAULT_COLLISION_MODEL
    c.labels = labels.default_config()
    c.grasps = pipeline.grasp_config()  # goal grasps (pickable) and pile grasps (reorientable), as the pipeline's
    c.primitives = primitives.default_config()  # the regrasp checks (pickable) and the labels' plans (reorientable)
    return c


def default_reorientable_config() -> ConfigDict:
    """As the pickable config, with (grasp in the pile, candidate) pairs per unit instead of drops."""
    c = default_pickable_config()
    del c.candidates_per_unit, c.grasps_per_candidate, c.labels
    del c.settle_engine, c.mjx_units_per_round, c.mjx_batch, c.mjx_queue, c.warp_batch, c.warp_queue
    del c.settle_devices
    c.pairs_per_unit = 32
    c.preput = 0.10
    c.primitives.ik_restarts = 8  # labels search harder than the online pipeline (fewer false negatives)
    return c


def _seed_range(c: ConfigDict, field: str) -> range:
    lo, hi = getattr(c, field)
    if not 0 <= lo <= hi:
        raise ConfigError(f"{field} must be [start, stop) with 0 <= start <= stop, got {getattr(c, field)}")
    return range(int(lo), int(hi))


def splits(c: ConfigDict) -> dict[str, list[int]]:
    """Pile seeds per split; raises ConfigError if they overlap."""
    out = {f.split("_")[0]: list(_seed_range(c, f)) for f in SPLIT_FIELDS}
    seen: set[int] = set()
    for name, seeds in out.items():
        if seen & set(seeds):
            raise ConfigError(f"the {name} pile seeds overlap another split's")
        seen |= set(seeds)
    return out


def units(c: ConfigDict) -> Iterator[Unit]:
    """The work units of a config, in a fixed order (faces drawn from each pile's seed)."""
    for split, seeds in splits(c).items():
        for seed in seeds:
            rng = np.random.default_rng([c.seed, seed])
            for slot in range(c.targets_per_pile):
                yield Unit(split, seed, slot, str(rng.choice(shelf.FACES)))


def check_piles(c: ConfigDict) -> None:
    """Raises SceneError, before any work, if ``c.piles`` names a pile folder that lacks a pile of some unit."""
    if c.piles:
        from sim import pile_dataset

        needed = {u.pile_seed for u in units(c)}
        pile_dataset.require(Path(c.piles), needed, "or leave --config.piles empty to simulate each pile")


_LABELS = {"pickable": ("pickable",), "reorientable": ("graspable", "placable", "reorientable")}
KINDS = tuple(_LABELS)


def driver_piles(c: ConfigDict, todo: list[Unit]) -> dict[int, object]:
    """The piles of ``c.piles`` that the units to do need, read in this process (empty without a pile folder)."""
    if not c.piles:
        return {}
    from sim import task

    return {s: task.load_or_make_pile(s, Path(c.piles)) for s in sorted({u.pile_seed for u in todo})}


def _work(
    unit: Unit, cj: str, g: GripperSpec, engine: settle_engines.Engine | None, pile
) -> tuple[Unit, dict[str, np.ndarray], np.ndarray | None, dict, float]:
    """One unit in a worker: pickable with the settle engine, reorientable without one."""
    import json

    t = time.perf_counter()
    c = ConfigDict(json.loads(cj))
    if engine is not None:
        samples, hm, stats = pickable_unit(unit, c, g, engine, pile)
    else:
        samples, hm, stats = reorientable_unit(unit, c, g, pile)
    return unit, samples, hm, stats, time.perf_counter() - t


# How drops are batched, not what they give.
ENGINE_ONLY = ("mjx_units_per_round", "mjx_batch", "mjx_queue", "warp_batch", "warp_queue", "settle_devices")


def identity(c: ConfigDict) -> dict:
    """What a dataset's samples depend on, recorded in its manifest and compared on resume: the config without the
    fields that only say how drops are batched, plus the drop physics of its settle engine
    (:func:`sim.settle_engines.default_physics`)."""
    out = {k: v for k, v in c.to_dict().items() if k not in ENGINE_ONLY}
    if "settle_engine" in out:
        out["drop_physics"] = settle_engines.default_physics(out["settle_engine"]).to_dict()
    return out


def settle_engine_config(c: ConfigDict) -> ConfigDict:
    """The settle engine config (:func:`sim.settle_engines.default_config`) that a pickable config's fields give:
    MuJoCo C labels with the world's physics, the batched engines with theirs."""
    e = settle_engines.default_config()
    e.name = c.settle_engine
    e.mjx.batch, e.mjx.queue = c.mjx_batch, c.mjx_queue
    e.warp.batch, e.warp.queue = c.warp_batch, c.warp_queue
    e.devices = c.settle_devices
    return e


def settle_engine(c: ConfigDict) -> settle_engines.Engine:
    """The settle engine a pickable config names; raises ConfigError naming the config fields at fault."""
    try:
        return settle_engines.make_engine(settle_engine_config(c))
    except ConfigError as e:
        where = f"settle_engine={c.settle_engine!r}"
        if c.settle_engine in ("mjx", "warp"):
            prefix = c.settle_engine
            where += f", {prefix}_batch={c[prefix + '_batch']}, {prefix}_queue={c[prefix + '_queue']}"
            where += f", settle_devices={c.settle_devices}"
        raise ConfigError(f"{where}: {e}") from e


def _prepare_work(unit: Unit, cj: str, g: GripperSpec, pile):
    import json

    return pickable_prepare(unit, ConfigDict(json.loads(cj)), g, pile)


def _label_work(prep, settled, cj: str) -> dict[str, np.ndarray]:
    import json

    return pickable_label(prep, settled, ConfigDict(json.loads(cj)))


def _pickable_rounds(
    pool: Pool,
    todo: list[Unit],
    c: ConfigDict,
    cj,
    g: GripperSpec,
    engine: settle_engines.Engine,
    piles: dict[int, object],
) -> Iterator[tuple[Unit, dict[str, np.ndarray], np.ndarray | None]]:
    """Pickable units in rounds of ``mjx_units_per_round`` for a batched engine (MJX or MuJoCo Warp on a device):
    scenes and candidates in the pool, every round's drops settled by class in this process, labels in the pool.
    Pipelined: while the engine settles round k, the pool labels round k - 1 and prepares round k + 1, so neither
    the device nor the CPU cores wait for the other's whole round. Units come out in order."""
    from sim import drops

    step = max(1, c.mjx_units_per_round)
    rounds = [todo[start : start + step] for start in range(0, len(todo), step)]

    def prepare(chunk: list[Unit]) -> list[Future]:
        return [pool.submit(_prepare_work, u, cj, g, piles.get(u.pile_seed)) for u in chunk]

    def finish(chunk: list[Unit], preps: list, labels: dict[int, Future]):
        for i, unit in enumerate(chunk):
            yield unit, labels[i].result() if i in labels else empty_samples("pickable"), preps[i][1]

    prepared = prepare(rounds[0]) if rounds else []
    previous = None
    for k, chunk in enumerate(rounds):
        preps = [f.result() for f in prepared]
        if k + 1 < len(rounds):
            prepared = prepare(rounds[k + 1])
        ready = [i for i, (p, _, _) in enumerate(preps) if p is not None]
        settled: dict[int, drops.DropResult] = {}
        for name in sorted({preps[i][0].class_name for i in ready}):
            mine = [i for i in ready if preps[i][0].class_name == name]
            result = engine.settle(name, np.concatenate([preps[i][0].released for i in mine]))
            ends = np.cumsum([len(preps[i][0].released) for i in mine])
            for i, a, b in zip(mine, np.concatenate([[0], ends[:-1]]), ends, strict=True):
                settled[i] = result[a:b]
        labels = {i: pool.submit(_label_work, preps[i][0], settled[i], cj) for i in ready}
        if previous is not None:
            yield from finish(*previous)
        previous = (chunk, preps, labels)
    if previous is not None:
        yield from finish(*previous)


def generate(
    out: Path,
    kind: str,
    c: ConfigDict,
    workers: int | None = None,
    progress: bool = True,
    executor: Executor | None = None,
) -> dict:
    """Generates (or resumes) a dataset of ``kind`` on ``executor`` (default: a process pool of ``workers``, all
    cores if None); returns a summary.

    The summary says the dataset is complete (``complete``: every unit is on disk when this returns), with how many
    ``units`` and ``samples`` in all, how many units this run ``generated`` and how many it ``kept_from_before``; a
    run that generated units adds their positive rate per label, seconds and samples/s, and a run that found
    damaged files (``replaced_damaged``: each with what was wrong) regenerated their units.

    Raises:
      ConfigError: unknown kind or overlapping splits; AssetError: unknown gripper or robot collision model;
        DatasetError: ``out`` holds another run's data; FolderBusyError: another run is writing to ``out``;
        SceneError: ``config.piles`` lacks piles the units need.
    """
    if kind not in KINDS:
        raise ConfigError(unknown("dataset kind", kind, KINDS))
    g = gripper(c.gripper)  # resolved once; the workers get the spec
    as_collision_model(c.robot_collision)  # an unknown name fails before any work
    engine = settle_engine(c) if kind == "pickable" else None  # chosen once, before any work
    seeds = splits(c)
    check_piles(c)
    executor = executor or LocalExecutor(workers or os.cpu_count() or 1)
    cj = c.to_json()
    n_samples = 0
    positives = dict.fromkeys(_LABELS[kind], 0)
    # Locked before the writer opens the folder: opening deletes leftover *.tmp files, which would be the
    # unfinished shards of another run writing there.
    with folder_lock.locked(out, "`rb generate` run"):
        writer = DatasetWriter(out, kind, identity(c), g.name, objects.TARGET_CLASSES, c.shard_size, seeds)
        every = list(units(c))
        todo = [u for u in every if not writer.is_done(u.unit_id)]
        t0 = time.perf_counter()
        bar = tqdm(total=len(todo), desc=f"{kind} units", unit="unit", disable=not progress)
        with writer, executor.pool() as pool:
            shared_cj = pool.share(cj)
            piles = {s: pool.share(p) for s, p in driver_piles(c, todo).items()}
            if engine is not None and engine.batched:
                results = _pickable_rounds(pool, todo, c, shared_cj, g, engine, piles)
            else:
                shared_engine = pool.share(engine)
                futures = [pool.submit(_work, u, shared_cj, g, shared_engine, piles.get(u.pile_seed)) for u in todo]
                results = ((u, s, hm) for u, s, hm, _, _ in (f.result() for f in futures))
            for unit, samples, hm in results:
                writer.write_unit(unit.unit_id, unit.split, samples, {} if hm is None else {unit.pile_seed: hm})
                n_samples += len(samples["pile_seed"])
                for k in positives:
                    positives[k] += int(samples[k].sum())
                bar.update()
                bar.set_postfix(samples=n_samples)
        bar.close()
    seconds = time.perf_counter() - t0
    counts = read_manifest(out)["counts"]
    summary: dict = {
        "kind": kind,
        "out": str(out),
        "complete": True,
        "units": len(every),
        "samples": sum(counts[s]["samples"] for s in seeds),
        "generated": len(todo),
        "kept_from_before": len(every) - len(todo),
    }
    if writer.replaced:  # deleted on opening; their units are among those generated
        summary["replaced_damaged"] = [f"{p.path.relative_to(out)}: {p.reason}" for p in writer.replaced]
    if todo:
        summary |= {
            "generated_samples": n_samples,
            "positive_rate": {k: round(v / n_samples, 4) if n_samples else None for k, v in positives.items()},
            "seconds": round(seconds, 2),
            "samples_per_s": round(n_samples / seconds, 2) if seconds > 0 else None,
            "workers": executor.workers,
            "executor": executor.name,
        }
    return summary
