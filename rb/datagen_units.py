"""What one work unit of data generation computes, in a worker: its samples, its pile's heightmap and its stats.

A unit is a pile, one of its target-class objects and a goal face (:class:`Unit`); :mod:`rb.datagen` lists the
units of a config and runs them in a process pool.

Pickable: in the unit's task scene, the goal-feasible grasps are sampled on the target at its goal pose (visible
from the shelf opening), the reorientation candidates of the target's class are built against the pile heightmap
without the target (:mod:`plan.candidates`), ``candidates_per_unit`` of them are released and settled by the engine
``settle_engine`` names (:mod:`sim.settle_engines`: MuJoCo C in the workers by default, MJX batched on a GPU), and
each settled pose is labelled for ``grasps_per_candidate`` random goal grasps by
:class:`plan.labels.PickableLabeller`. A drop that did not settle or left the table is labelled not pickable. The
two phases (:func:`pickable_prepare`, :func:`pickable_label`) are apart so that a batched engine can settle many
units' drops at once between them.

Reorientable: (grasp in the pile, candidate) pairs, each labelled by planning the chain between them.

Each unit is seeded from ``(config.seed, pile seed, slot, face)``, so a resumed run writes the same samples.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from ml_collections import ConfigDict

from rbcore.dataset import schema
from rbcore.errors import ConfigError, unknown
from sim import objects, settle_engines, shelf
from sim.collision_models import CollisionModel
from sim.grippers import GripperSpec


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


def _pile(seed: int, c: ConfigDict, pile):
    """The unit's pile: the one the driver read from ``c.piles`` and sent, else simulated here from its seed."""
    from sim import task

    if pile is not None:
        return pile
    return task.load_or_make_pile(seed, Path(c.piles) if c.piles else None)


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
    collision: CollisionModel  # the robot's collision model in the labels' planning scenes (the task scene's)


def pickable_prepare(
    unit: Unit, c: ConfigDict, g: GripperSpec, pile=None
) -> tuple[PickablePrep | None, np.ndarray | None, dict]:
    """Phase 1 of a pickable unit (in a worker) with gripper ``g`` and its ``pile`` (None: read or simulated here):
    (prep, or None if nothing to release; pile heightmap; stats)."""
    from plan import candidates as cand_lib
    from plan.planning_scene import pile_heightmap
    from rb import pipeline
    from sim import raycast, task

    rng = np.random.default_rng([c.seed, unit.pile_seed, unit.slot, shelf.FACES.index(unit.face)])
    stats = {"goal_grasps": 0, "candidates": 0, "settled": 0}
    pile = _pile(unit.pile_seed, c, pile)
    target = unit_target(unit, pile, c)
    if target is None:
        return None, None, stats
    ts = task.build_task_scene(task.Task(unit.pile_seed, unit.face, target), g, pile=pile, collision=c.robot_collision)
    d = ts.new_data()
    cls = ts.target_class
    scene_hm = raycast.heightmap(ts.world.model, d)
    hm = pile_heightmap(ts.world, d, exclude=(ts.target,))
    goal = pipeline.goal_grasps(ts, d, rng, c.grasps)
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
        collision=ts.collision,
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
            prep.gripper,
            prep.class_name,
            prep.heightmap,
            c.labels,
            shelf_config=prep.shelf_config,
            collision=prep.collision,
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
        collision=prep.collision,
    )
    ctx = primitives.MotionContext.for_scene(scene, rng, c.primitives)
    return ctx, shelf.OPENING_DIRECTION * c.primitives.preplace_distance


def pickable_unit(
    unit: Unit, c: ConfigDict, g: GripperSpec, engine: settle_engines.Engine, pile=None
) -> tuple[dict[str, np.ndarray], np.ndarray | None, dict]:
    """Samples, the pile heightmap (None for a unit without a target) and stats of one unit with gripper ``g``, its
    drops settled in this process by ``engine`` (:func:`rb.datagen.settle_engine`)."""
    prep, scene_hm, stats = pickable_prepare(unit, c, g, pile)
    if prep is None:
        return empty_samples("pickable"), scene_hm, stats
    settled = engine.settle(prep.class_name, prep.released)
    stats["settled"] = int(settled.settled.sum())
    return pickable_label(prep, settled, c), scene_hm, stats


def empty_samples(kind: str) -> dict[str, np.ndarray]:
    """The samples of a unit that gave none: zero-length arrays of every field of ``kind``."""
    return {k: np.zeros((0, *s), dtype=t) for k, (t, s) in schema(kind).items()}


def reorientable_unit(
    unit: Unit, c: ConfigDict, g: GripperSpec, pile=None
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
    pile = _pile(unit.pile_seed, c, pile)
    target = unit_target(unit, pile, c)
    if target is None:
        return empty_samples("reorientable"), None, stats
    ts = task.build_task_scene(task.Task(unit.pile_seed, unit.face, target), g, pile=pile, collision=c.robot_collision)
    d = ts.new_data()
    cls = ts.target_class
    T_init = ts.pile.poses[ts.target]
    scene_hm = raycast.heightmap(ts.world.model, d)
    hm = pile_heightmap(ts.world, d, exclude=(ts.target,))
    grasps = pipeline.pick_grasps(ts, d, rng, c.grasps)
    cands = cand_lib.reorientation_candidates(cls, hm)
    stats.update(pick_grasps=len(grasps), candidates=len(cands))
    if len(grasps) == 0 or len(cands) == 0:
        return empty_samples("reorientable"), scene_hm, stats
    scene = PlanningScene(
        gripper=g,
        heightmap=hm,
        target_class=cls,
        T_world_target=T_init,
        static_objects=tuple((ts.goal.class_name, p) for p in ts.goal.row_poses),
        shelf_config=ts.shelf_config,
        collision=ts.collision,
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
