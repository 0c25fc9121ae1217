"""Tasks: (pile seed, target object, goal face) -> the full world with robot, pile, shelf row and goal pose.

A task string is ``SEED:FACE`` or ``SEED:FACE:INDEX`` (e.g. ``1000:front``); INDEX picks the target among the
pile's objects, and without it the target is drawn with the pile seed among the pile's target-class objects whose
top-down visibility exceeds :data:`MIN_VISIBILITY` (the original protocol's 0.95), so the three goal faces of a
seed share one target. The goal slot along the shelf row is drawn from (pile seed, target). The pile of a seed is
read from a pile folder when given, else generated on the fly (deterministic).
"""

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import SceneError, unknown
from sim import objects as object_registry
from sim import pile as pile_lib
from sim import pile_dataset, raycast, scene, shelf
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, CollisionModel, as_collision_model
from sim.grippers import GripperSpec, as_gripper

MIN_VISIBILITY = 0.95


@dataclass(frozen=True)
class Task:
    """A placement task.

    Attributes:
      pile_seed: Seed of the pile.
      face: Goal face (see :data:`sim.shelf.FACES`).
      target: Index of the target among the pile's kept objects, or None to draw it.
    """

    pile_seed: int
    face: str
    target: int | None = None

    @staticmethod
    def parse(text: str) -> "Task":
        """Parses ``SEED:FACE[:INDEX]``; raises SceneError with the expected format on bad input."""
        parts = text.strip().split(":")
        fmt = "expected SEED:FACE or SEED:FACE:INDEX, e.g. 1000:front"
        if len(parts) not in (2, 3):
            raise SceneError(f"bad task {text!r}: {fmt}")
        try:
            seed = int(parts[0])
        except ValueError:
            raise SceneError(f"bad task {text!r}: seed {parts[0]!r} is not an integer; {fmt}") from None
        if seed < 0:
            raise SceneError(f"bad task {text!r}: the seed must be >= 0")
        if parts[1] not in shelf.FACES:
            raise SceneError(f"bad task {text!r}: " + unknown("goal face", parts[1], shelf.FACES))
        target = None
        if len(parts) == 3:
            try:
                target = int(parts[2])
            except ValueError:
                raise SceneError(f"bad task {text!r}: target index {parts[2]!r} is not an integer") from None
        return Task(seed, parts[1], target)

    def __str__(self) -> str:
        return f"{self.pile_seed}:{self.face}" + ("" if self.target is None else f":{self.target}")


@dataclass
class TaskScene:
    """A task's world.

    Attributes:
      task: The task, with the target index resolved.
      pile: The pile (instances ``0 .. n_pile-1`` of the world).
      goal: The shelf goal; the row objects are instances ``n_pile ..`` of the world.
      world: The compiled world (robot, table, shelf, pile, row).
      target: Instance index of the target object.
      gripper: The gripper.
      shelf_config: The shelf's config (None: :func:`sim.shelf.default_config`); planning models use it too.
      collision: The robot's collision model in ``world``; planning models of the task use it too, so that plans
        are checked against the geometry they are executed with.
    """

    task: Task
    pile: pile_lib.Pile
    goal: shelf.ShelfGoal
    world: scene.World
    target: int
    gripper: GripperSpec
    shelf_config: ConfigDict | None = None
    collision: CollisionModel = COLLISION_MODELS[DEFAULT_COLLISION_MODEL]

    @property
    def target_class(self) -> str:
        """Class of the target object."""
        return self.world.object_classes[self.target]

    def new_data(self, q: np.ndarray | None = None) -> mujoco.MjData:
        """Fresh MjData with objects at their initial poses and the arm at rest at q (7,) (default: home), the
        servos holding it, kinematics computed."""
        from sim import robot

        m = self.world.model
        d = mujoco.MjData(m)
        q = robot.HOME_Q if q is None else np.asarray(q, dtype=float)
        d.qpos[robot.joint_qpos_adr(m)] = q
        pos_ids, _ = robot.actuator_ids(m)
        d.ctrl[pos_ids] = q
        mujoco.mj_forward(m, d)
        return d


def load_or_make_pile(seed: int, pile_dir: Path | None = None, config: ConfigDict | None = None) -> pile_lib.Pile:
    """The pile of ``seed``: from ``pile_dir`` (``*/pile_<seed>.json``) if given, else simulated now."""
    if pile_dir is not None:
        path = pile_dataset.find(pile_dir, seed)
        if path is None:
            raise SceneError(f"no pile with seed {seed} under {pile_dir}; generate it with `rb generate piles`")
        return pile_lib.Pile.load(path)
    return pile_lib.simulate_pile(seed, config)


def visibility(pile: pile_lib.Pile, config: ConfigDict | None = None) -> np.ndarray:
    """Top-down visibility (n,) of each pile object: the share of its silhouette seen from above in the pile.

    Orthographic rays on the heightmap grid (``config``: :func:`sim.raycast.heightmap_config`); an object's
    silhouette is the set of rays that hit it when it lies alone on the table.
    """
    c = config or raycast.heightmap_config()
    world = pile_lib.build_pile_world(pile.classes, pile_lib.default_config(), with_bin=False)
    m = world.model
    d = mujoco.MjData(m)
    world.set_object_poses(d, pile.poses)
    mujoco.mj_kinematics(m, d)
    seen = raycast.top_down_bodies(m, d, c)
    out = np.zeros(world.n_objects)
    for i, body in enumerate(world.object_bodies):
        alone = pile_lib.parked_poses(world.n_objects)
        alone[i] = pile.poses[i]
        world.set_object_poses(d, alone)
        mujoco.mj_kinematics(m, d)
        silhouette = raycast.top_down_bodies(m, d, c) == body
        out[i] = np.count_nonzero(silhouette & (seen == body)) / max(int(np.count_nonzero(silhouette)), 1)
    return out


def choose_target(pile: pile_lib.Pile, task: Task, min_visibility: float = MIN_VISIBILITY) -> int:
    """The target instance: ``task.target`` if given (validated), else drawn among visible target-class objects."""
    if task.target is not None:
        if not 0 <= task.target < len(pile.classes):
            raise SceneError(f"target index {task.target} out of range: the pile has {len(pile.classes)} objects")
        if pile.classes[task.target] not in object_registry.TARGET_CLASSES:
            raise SceneError(f"object {task.target} ({pile.classes[task.target]}) is a distractor, not a target class")
        return task.target
    vis = visibility(pile)
    cands = [i for i, c in enumerate(pile.classes) if c in object_registry.TARGET_CLASSES and vis[i] > min_visibility]
    if not cands:
        raise SceneError(
            f"pile {pile.seed} holds no target-class object with top-down visibility > {min_visibility} "
            f"(visibilities: {', '.join(f'{v:.2f}' for v in vis)}); name one with SEED:FACE:INDEX"
        )
    rng = np.random.default_rng(task.pile_seed)
    return int(rng.choice(cands))


def build_task_scene(
    task: Task,
    gripper: GripperSpec | str,
    pile: pile_lib.Pile | None = None,
    pile_dir: Path | None = None,
    shelf_config: ConfigDict | None = None,
    collision: CollisionModel | str = COLLISION_MODELS[DEFAULT_COLLISION_MODEL],
) -> TaskScene:
    """Builds the world of a task: robot with ``gripper``, table, pile, shelf, and the row of the target's class.

    ``gripper`` and ``collision`` (the robot's collision model, :mod:`sim.collision_models`) are specs or registry
    names (resolved first: an unknown name fails before any pile is made).
    """
    g = as_gripper(gripper)
    cm = as_collision_model(collision)
    p = pile if pile is not None else load_or_make_pile(task.pile_seed, pile_dir)
    target = choose_target(p, task)
    goal = shelf.shelf_goal(p.classes[target], task.face, shelf_config, np.random.default_rng([task.pile_seed, target]))
    spec = scene.new_world_spec(gripper=g, collision=cm)
    shelf.add_shelf(spec, shelf_config)
    slots = [scene.ObjectSlot(c, pose) for c, pose in zip(p.classes, p.poses, strict=True)]
    slots += [scene.ObjectSlot(goal.class_name, pose) for pose in goal.row_poses]
    scene.add_objects(spec, slots, g)
    world = scene.compile_world(spec, slots, g)
    return TaskScene(Task(task.pile_seed, task.face, target), p, goal, world, target, g, shelf_config, cm)
