"""Labelled data for the learned scorers, generated scene by scene in a process pool.

Pickable: a work unit is (pile seed, target object, goal face). In its task scene,
the goal-feasible grasps are sampled on the target at its goal pose (visible from the shelf opening), the
reorientation candidates of the target's class are built against the pile heightmap without the target
(:mod:`plan.candidates`), ``candidates_per_unit`` of them are released and settled by the engine ``settle_engine``
names (:mod:`sim.settle_engines`: MuJoCo C in the workers by default, MJX batched on a GPU), and each settled pose
is labelled for ``grasps_per_candidate`` random goal grasps by :class:`plan.labels.PickableLabeller`. A drop that
did not settle or left the table is labelled not pickable. Each unit is seeded from ``(config.seed, pile seed,
slot, face)`` and written whole (:class:`rbcore.dataset.DatasetWriter`), so a killed run resumes where it stopped.
"""

import os
import time
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from ml_collections import ConfigDict
from tqdm import tqdm

from rbcore import folder_lock
from rbcore.dataset import DatasetWriter, read_manifest
from rbcore.errors import ConfigError, unknown
from rbcore.process_pool import spawn_pool
from sim import objects, settle_engines, shelf
from sim.grippers import DEFAULT_GRIPPER, GripperSpec, gripper

SPLIT_FIELDS = ("train_seeds", "val_seeds", "test_seeds")


def default_pickable_config() -> ConfigDict:
    """Where the piles come from, how many units and samples, and the labelling geometry."""
    from plan import labels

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
    # the batched engines' physics) or "mjx" (each round's drops batched by class on the default JAX device, e.g.
    # a GPU, in the main process, with the batched engines' physics); see settle_engine.
    c.settle_engine = "c"
    mjx = settle_engines.default_config().mjx
    c.mjx_units_per_round = 256  # units whose drops are settled together (mjx)
    c.mjx_batch = mjx.batch  # MJX slots per class (mjx)
    c.mjx_queue = mjx.queue  # drops per compiled MJX call: one compilation per class serves any count (mjx)
    c.shard_size = 4096
    c.labels = labels.default_config()
    return c


def default_reorientable_config() -> ConfigDict:
    """As the pickable config, with (grasp in the pile, candidate) pairs per unit instead of drops."""
    from plan import primitives

    c = default_pickable_config()
    del c.candidates_per_unit, c.grasps_per_candidate, c.labels
    del c.settle_engine, c.mjx_units_per_round, c.mjx_batch, c.mjx_queue
    c.pairs_per_unit = 32
    c.preput = 0.10
    c.primitives = primitives.default_config()  # the labels plan on the pile heightmap
    c.primitives.ik_restarts = 8  # labels search harder than the online pipeline (fewer false negatives)
    return c


@dataclass(frozen=True)
class Unit:
    """One work unit: a pile, the ``slot``-th of its target-class objects (in a seeded order) and a goal face.

    The target is resolved in the worker from the pile, so listing units needs no pile simulation; a pile with
    fewer target-class objects than slots gives empty units.
    """

    split: str
    pile_seed: int
    slot: int
    face: str

    @property
    def unit_id(self) -> str:
        return f"pile{self.pile_seed}_slot{self.slot}_{self.face}"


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


def _pile(seed: int, c: ConfigDict):
    from sim import task

    return task.load_or_make_pile(seed, Path(c.piles) if c.piles else None)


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


def unit_target(unit: Unit, pile, c: ConfigDict) -> int | None:
    """The target instance of a unit in its pile, or None if the pile has too few target-class objects."""
    cands = [i for i, name in enumerate(pile.classes) if name in objects.TARGET_CLASSES]
    order = np.random.default_rng([c.seed, unit.pile_seed, 1]).permutation(len(cands))
    return cands[int(order[unit.slot])] if unit.slot < len(cands) else None


@dataclass
class PickablePrep:
    """A pickable unit between its two phases: the released candidates to settle and what labelling them needs."""

    unit: Unit
    gripper: GripperSpec
    rng: np.random.Generator  # the unit's generator, advanced past the candidate choice
    class_name: str
    init_pose: np.ndarray  # (7,) the target in the pile
    released: np.ndarray  # (k, 7) candidate poses to release
    heightmap: np.ndarray  # the pile without the target (labelling's collision model)
    shelf_config: ConfigDict | None
    goal_T_obj_tcp: np.ndarray  # (G, 7) goal-feasible grasps (T_obj_tcp)
    goal_points: np.ndarray  # (G, 3)
    goal_normals: np.ndarray  # (G, 3)
    goal_pose: np.ndarray  # (7,) where the target goes on the shelf (the regrasp checks)
    row: tuple[tuple[str, np.ndarray], ...]  # the shelf row's objects (class, pose)


def pickable_prepare(unit: Unit, c: ConfigDict, g: GripperSpec) -> tuple[PickablePrep | None, np.ndarray | None, dict]:
    """Phase 1 of a pickable unit (in a worker) with gripper ``g``: (prep, or None if nothing to release; pile
    heightmap; stats)."""
    from plan import candidates as cand_lib
    from plan.planning_scene import pile_heightmap
    from rb import pipeline
    from sim import raycast, task

    rng = np.random.default_rng([c.seed, unit.pile_seed, unit.slot, shelf.FACES.index(unit.face)])
    stats = {"goal_grasps": 0, "candidates": 0, "settled": 0}
    pile = _pile(unit.pile_seed, c)
    target = unit_target(unit, pile, c)
    if target is None:
        return None, None, stats
    ts = task.build_task_scene(task.Task(unit.pile_seed, unit.face, target), g, pile=pile)
    d = ts.new_data()
    cls = ts.target_class
    scene_hm = raycast.heightmap(ts.world.model, d)
    hm = pile_heightmap(ts.world, d, exclude=(ts.target,))
    goal = pipeline.goal_grasps(ts, d, rng, pipeline.default_config().grasps)
    stats["goal_grasps"] = len(goal)
    if len(goal) == 0:
        return None, scene_hm, stats
    cands = cand_lib.reorientation_candidates(cls, hm)
    stats["candidates"] = len(cands)
    if len(cands) == 0:
        return None, scene_hm, stats
    pick = rng.choice(len(cands), size=min(c.candidates_per_unit, len(cands)), replace=False)
    prep = PickablePrep(
        unit=unit,
        gripper=g,
        rng=rng,
        class_name=cls,
        init_pose=np.asarray(ts.pile.poses[ts.target], float),
        released=cands.poses[pick],
        heightmap=hm,
        shelf_config=ts.shelf_config,
        goal_T_obj_tcp=goal.T_obj_tcp,
        goal_points=goal.points,
        goal_normals=goal.normals,
        goal_pose=np.asarray(ts.goal.goal_pose, float),
        row=tuple((ts.goal.class_name, np.asarray(p, float)) for p in ts.goal.row_poses),
    )
    return prep, scene_hm, stats


def pickable_label(prep: PickablePrep, settled, c: ConfigDict) -> dict[str, np.ndarray]:
    """Phase 2 of a pickable unit (in a worker): samples from its settled drops (:class:`sim.drops.DropResult`),
    labelled by the check ``c.labels.check`` (:data:`plan.labels.PICKABLE_CHECKS`)."""
    from plan import labels
    from sim.robot import HOME_Q

    rng = prep.rng
    check = c.labels.check
    if check not in labels.PICKABLE_CHECKS:
        raise ConfigError(unknown("pickable check", check, labels.PICKABLE_CHECKS))
    if check == "approach":
        labeller = labels.PickableLabeller(
            prep.gripper, prep.class_name, prep.heightmap, c.labels, shelf_config=prep.shelf_config
        )
    else:  # its own generator for IK and RRT, so that both regrasp checks draw the same grasps
        u = prep.unit
        ctx, offset = _regrasp_context(prep, c, np.random.default_rng([c.seed, u.pile_seed, u.slot, 3]))
    rows = []
    n_goal = len(prep.goal_T_obj_tcp)
    for i in range(len(prep.released)):
        for g in rng.choice(n_goal, size=min(c.grasps_per_candidate, n_goal), replace=False):
            ok = bool(settled.settled[i])
            if ok and check == "approach":
                ok = labeller.label(settled.poses[i], prep.goal_T_obj_tcp[g : g + 1], rng, HOME_Q).pickable
            elif ok:
                ok = labels.regrasp_label(
                    ctx,
                    settled.poses[i],
                    prep.goal_T_obj_tcp[g],
                    prep.goal_pose,
                    offset,
                    HOME_Q,
                    plan=check == "regrasp_plan",
                )
            rows.append((i, int(g), ok))
    n = len(rows)
    idx = np.array([r[0] for r in rows], dtype=int)
    gi = np.array([r[1] for r in rows], dtype=int)
    return {
        "pile_seed": np.full(n, prep.unit.pile_seed, np.int64),
        "class_id": np.full(n, objects.TARGET_CLASSES.index(prep.class_name), np.int32),
        "init_pose": np.repeat(prep.init_pose[None].astype(np.float32), n, axis=0),
        "candidate_pose": prep.released[idx].astype(np.float32),
        "grasp_point": prep.goal_points[gi].astype(np.float32),
        "grasp_axis": (-prep.goal_normals[gi]).astype(np.float32),
        "pickable": np.array([r[2] for r in rows], dtype=bool),
    }


def _regrasp_context(prep: PickablePrep, c: ConfigDict, rng: np.random.Generator):
    """(motion context, pre-place offset) of a pickable unit's regrasp checks: the pile's height field without the
    target, the shelf and its row, the primitives of a height-field scene."""
    from plan import primitives
    from plan.planning_scene import PlanningScene

    scene = PlanningScene(
        gripper=prep.gripper,
        heightmap=prep.heightmap,
        target_class=prep.class_name,
        T_world_target=prep.init_pose,
        static_objects=prep.row,
        shelf_config=prep.shelf_config,
    )
    config = primitives.default_config()
    ctx = primitives.MotionContext.for_scene(scene, rng, config)
    return ctx, shelf.OPENING_DIRECTION * config.preplace_distance


def pickable_unit(
    unit: Unit, c: ConfigDict, g: GripperSpec, engine: settle_engines.Engine | None = None
) -> tuple[dict[str, np.ndarray], np.ndarray | None, dict]:
    """Samples, the pile heightmap (None for a unit without a target) and stats of one unit with gripper ``g``, its
    drops settled in this process by ``engine`` (default: the config's, :func:`settle_engine`)."""
    prep, scene_hm, stats = pickable_prepare(unit, c, g)
    if prep is None:
        return _empty("pickable"), scene_hm, stats
    settled = (settle_engine(c) if engine is None else engine).settle(prep.class_name, prep.released)
    stats["settled"] = int(settled.settled.sum())
    return pickable_label(prep, settled, c), scene_hm, stats


def _empty(kind: str) -> dict[str, np.ndarray]:
    from rbcore.dataset import schema

    return {k: np.zeros((0, *s), dtype=t) for k, (t, s) in schema(kind).items()}


def reorientable_unit(
    unit: Unit, c: ConfigDict, g: GripperSpec
) -> tuple[dict[str, np.ndarray], np.ndarray | None, dict]:
    """Samples, the pile heightmap (None without a target) and stats of one reorientable unit with gripper ``g`` (in
    a worker)."""
    from plan import candidates as cand_lib
    from plan import primitives
    from plan.labels import reorientable_label
    from plan.planning_scene import PlanningScene, pile_heightmap
    from rb import pipeline
    from sim import raycast, task
    from sim.robot import HOME_Q

    rng = np.random.default_rng([c.seed, unit.pile_seed, unit.slot, shelf.FACES.index(unit.face), 2])
    stats = {"pick_grasps": 0, "candidates": 0}
    pile = _pile(unit.pile_seed, c)
    target = unit_target(unit, pile, c)
    if target is None:
        return _empty("reorientable"), None, stats
    ts = task.build_task_scene(task.Task(unit.pile_seed, unit.face, target), g, pile=pile)
    d = ts.new_data()
    cls = ts.target_class
    T_init = ts.pile.poses[ts.target]
    scene_hm = raycast.heightmap(ts.world.model, d)
    hm = pile_heightmap(ts.world, d, exclude=(ts.target,))
    grasps = pipeline.pick_grasps(ts, d, rng, pipeline.default_config().grasps)
    cands = cand_lib.reorientation_candidates(cls, hm)
    stats.update(pick_grasps=len(grasps), candidates=len(cands))
    if len(grasps) == 0 or len(cands) == 0:
        return _empty("reorientable"), scene_hm, stats
    scene = PlanningScene(
        gripper=g,
        heightmap=hm,
        target_class=cls,
        T_world_target=T_init,
        static_objects=tuple((ts.goal.class_name, p) for p in ts.goal.row_poses),
        shelf_config=ts.shelf_config,
    )
    ctx = primitives.MotionContext.for_scene(scene, rng, c.primitives)
    g_idx = rng.integers(0, len(grasps), c.pairs_per_unit)
    c_idx = rng.integers(0, len(cands), c.pairs_per_unit)
    labels = [
        reorientable_label(ctx, T_init, grasps.T_obj_tcp[g], cands.poses[k], HOME_Q, c.preput)
        for g, k in zip(g_idx, c_idx, strict=True)
    ]
    n = len(labels)
    samples = {
        "pile_seed": np.full(n, unit.pile_seed, np.int64),
        "class_id": np.full(n, objects.TARGET_CLASSES.index(cls), np.int32),
        "init_pose": np.repeat(T_init[None].astype(np.float32), n, axis=0),
        "candidate_pose": cands.poses[c_idx].astype(np.float32),
        "grasp_point": grasps.points[g_idx].astype(np.float32),
        "grasp_axis": (-grasps.normals[g_idx]).astype(np.float32),
        "graspable": np.array([x.graspable for x in labels]),
        "placable": np.array([x.placable for x in labels]),
        "reorientable": np.array([x.reorientable for x in labels]),
        "length": np.array([x.length if x.reorientable else 0.0 for x in labels], np.float32),
    }
    return samples, scene_hm, stats


_UNIT_FUNCTIONS = {"pickable": pickable_unit, "reorientable": reorientable_unit}
_LABELS = {"pickable": ("pickable",), "reorientable": ("graspable", "placable", "reorientable")}
KINDS = tuple(_UNIT_FUNCTIONS)


def _work(
    args: tuple[str, Unit, str, GripperSpec, settle_engines.Engine | None],
) -> tuple[Unit, dict[str, np.ndarray], np.ndarray | None, dict, float]:
    import json

    kind, unit, cj, g, engine = args
    t = time.perf_counter()
    c = ConfigDict(json.loads(cj))
    samples, hm, stats = pickable_unit(unit, c, g, engine) if engine is not None else _UNIT_FUNCTIONS[kind](unit, c, g)
    return unit, samples, hm, stats, time.perf_counter() - t


ENGINE_ONLY = ("mjx_units_per_round", "mjx_batch", "mjx_queue")  # how drops are batched, not what they give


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
    return e


def settle_engine(c: ConfigDict) -> settle_engines.Engine:
    """The settle engine a pickable config names; raises ConfigError naming the config fields at fault."""
    try:
        return settle_engines.make_engine(settle_engine_config(c))
    except ConfigError as e:
        where = f"settle_engine={c.settle_engine!r}"
        if c.settle_engine == "mjx":
            where += f", mjx_batch={c.mjx_batch}, mjx_queue={c.mjx_queue}"
        raise ConfigError(f"{where}: {e}") from e


def _prepare_work(args: tuple[Unit, str, GripperSpec]):
    import json

    unit, cj, g = args
    return pickable_prepare(unit, ConfigDict(json.loads(cj)), g)


def _label_work(args) -> dict[str, np.ndarray]:
    import json

    prep, settled, cj = args
    return pickable_label(prep, settled, ConfigDict(json.loads(cj)))


def _pickable_rounds(
    pool: ProcessPoolExecutor,
    todo: list[Unit],
    c: ConfigDict,
    cj: str,
    g: GripperSpec,
    engine: settle_engines.Engine,
) -> Iterator[tuple[Unit, dict[str, np.ndarray], np.ndarray | None]]:
    """Pickable units in rounds of ``mjx_units_per_round`` for a batched engine (MJX on the default JAX device):
    scenes and candidates in the pool, every round's drops settled by class in this process, labels in the pool.
    Pipelined: while the engine settles round k, the pool labels round k - 1 and prepares round k + 1, so neither
    the device nor the CPU cores wait for the other's whole round. Units come out in order."""
    from sim import drops

    step = max(1, c.mjx_units_per_round)
    rounds = [todo[start : start + step] for start in range(0, len(todo), step)]

    def prepare(chunk: list[Unit]) -> list[Future]:
        return [pool.submit(_prepare_work, (u, cj, g)) for u in chunk]

    def finish(chunk: list[Unit], preps: list, labels: dict[int, Future]):
        for i, unit in enumerate(chunk):
            yield unit, labels[i].result() if i in labels else _empty("pickable"), preps[i][1]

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
        labels = {i: pool.submit(_label_work, (preps[i][0], settled[i], cj)) for i in ready}
        if previous is not None:
            yield from finish(*previous)
        previous = (chunk, preps, labels)
    if previous is not None:
        yield from finish(*previous)


def generate(out: Path, kind: str, c: ConfigDict, workers: int | None = None, progress: bool = True) -> dict:
    """Generates (or resumes) a dataset of ``kind``; returns a summary.

    The summary says the dataset is complete (``complete``: every unit is on disk when this returns), with how many
    ``units`` and ``samples`` in all, how many units this run ``generated`` and how many it ``kept_from_before``; a
    run that generated units adds their positive rate per label, seconds and samples/s.

    Raises:
      ConfigError: unknown kind or overlapping splits; AssetError: unknown gripper; DatasetError: ``out`` holds
        another run's data; FolderBusyError: another run is writing to ``out``; SceneError: ``config.piles`` lacks
        piles the units need.
    """
    if kind not in _UNIT_FUNCTIONS:
        raise ConfigError(unknown("dataset kind", kind, KINDS))
    g = gripper(c.gripper)  # resolved once; the workers get the spec
    engine = settle_engine(c) if kind == "pickable" else None  # chosen once, before any work
    seeds = splits(c)
    check_piles(c)
    workers = workers or os.cpu_count() or 1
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
        with writer, spawn_pool(workers) as pool:
            if engine is not None and engine.batched:
                results = _pickable_rounds(pool, todo, c, cj, g, engine)
            else:
                work = [(kind, u, cj, g, engine) for u in todo]
                results = ((u, s, hm) for u, s, hm, _, _ in pool.map(_work, work, chunksize=1))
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
    if todo:
        summary |= {
            "generated_samples": n_samples,
            "positive_rate": {k: round(v / n_samples, 4) if n_samples else None for k, v in positives.items()},
            "seconds": round(seconds, 2),
            "samples_per_s": round(n_samples / seconds, 2) if seconds > 0 else None,
            "workers": workers,
        }
    return summary
