"""The planning model: what the robot knows about the world, as a :class:`PlanningScene` compiled with MjSpec.

The planning model holds the Panda with its gripper, the table, the shelf (and any known static objects, e.g.
the row of objects already on the shelf), the pile as a height field built from a heightmap that excludes the
target object, the target object's convex hulls at its estimated pose, and, when an object is held, that
object's hulls rigidly attached to the gripper. It is kept apart from the checks on it
(:class:`plan.collision.CollisionChecker`) so that the scene's description and its compilation can be read, built
and tested on their own.

Collision bits of the planning model (its own; the physics model's bits are in :mod:`sim.robot`):

====================  ========  ===========  ===========================================
role                  contype   conaffinity  collides with
====================  ========  ===========  ===========================================
robot links/gripper   1         2            environment, held object; not itself (*)
environment           2         5            robot, held object
held object           4         3            robot (not its own weld body), environment
====================  ========  ===========  ===========================================

(*) Robot self-collision goes through explicit ``<pair>`` elements, one per geom pair kept by
:func:`plan.self_collision_pairs.derive_self_collision`.

MuJoCo never tests geoms of one weld body against each other, so the held object (a child body of the gripper)
is not tested against the gripper and link7, to which it is rigidly fixed; it is tested against everything
else. The robot's first two links stand on (in) the table: ``world``-``panda/link1`` is excluded, and
``panda/link0`` shares the world's weld body, as in the physics model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from ml_collections import ConfigDict

from plan.self_collision_pairs import is_robot_geom, self_collision
from rbcore.errors import SceneError
from sim import objects as object_registry
from sim import raycast, scene, shelf
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, CollisionModel
from sim.grippers import DEFAULT_GRIPPER, GRIPPERS, GripperSpec

ROBOT_PLAN_BITS = (1, 2)
ENV_PLAN_BITS = (2, 5)
HELD_PLAN_BITS = (4, 3)

DEFAULT_MARGIN = 0.005
PILE_GEOM = "pile"
PILE_PREFIX = "pile"  # pile object i's geoms are named pile<i>/...
TARGET_BODY = "target"
HELD_PREFIX = "held/"
_EMPTY_PILE_HEIGHT = 1e-4  # a height field needs a positive elevation range


@dataclass(frozen=True)
class Box:
    """A static box obstacle: ``center`` (3,) and ``half_size`` (3,) in the world frame (m), axis-aligned."""

    name: str
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]


@dataclass(frozen=True)
class PlanningScene:
    """What the robot knows about the world.

    Attributes:
      gripper: Gripper variant.
      heightmap: (n, n) heights above the table (m) of the pile *without* the target, image convention of
        :func:`sim.raycast.heightmap` (row 0 = +y edge, column 0 = -x edge); None for no pile.
      heightmap_config: Its grid (:func:`sim.raycast.heightmap_config` if None).
      dilate_px: The height field is the heightmap max-filtered over (2 k + 1)^2 pixels, so that its linear
        interpolation between pixel centres stays above the true surface.
      target_class: Class of the target object (its hulls are placed at ``T_world_target``), or None.
      T_world_target: (7,) estimated pose of the target.
      static_objects: Other known objects as (class, (7,) pose), e.g. the row on the shelf.
      pile_objects: The pile's other objects as (class, (7,) pose), planned against with their collision hulls
        (the pile's true geometry; with a ``heightmap`` as well, both count). They can be left out of checks
        (:meth:`plan.collision.CollisionChecker.ignore_pile`).
      shelf: Whether to add the shelf; ``shelf_config`` is its config (:func:`sim.shelf.default_config`).
      boxes: Extra static boxes.
      held_classes: Classes that can be attached without a rebuild (the target class is always included).
      table_config: World layout (:func:`sim.scene.default_config` if None).
      collision: The robot's collision model (:mod:`sim.collision_models`): its links' geoms and its
        self-collision pairs; the execution world of a task must use the same (:attr:`sim.task.TaskScene.collision`).
    """

    gripper: GripperSpec = GRIPPERS[DEFAULT_GRIPPER]
    heightmap: np.ndarray | None = None
    heightmap_config: ConfigDict | None = None
    dilate_px: int = 1
    target_class: str | None = None
    T_world_target: np.ndarray | None = None
    static_objects: tuple[tuple[str, np.ndarray], ...] = ()
    pile_objects: tuple[tuple[str, np.ndarray], ...] = ()
    shelf: bool = True
    shelf_config: ConfigDict | None = None
    boxes: tuple[Box, ...] = ()
    held_classes: tuple[str, ...] = ()
    table_config: ConfigDict | None = field(default=None, repr=False)
    collision: CollisionModel = COLLISION_MODELS[DEFAULT_COLLISION_MODEL]

    def attachable(self) -> tuple[str, ...]:
        """Classes with a held body in the model: the target class, then ``held_classes``, no repeats."""
        names = ((self.target_class,) if self.target_class else ()) + tuple(self.held_classes)
        return tuple(dict.fromkeys(names))


def _max_filter(a: np.ndarray, k: int) -> np.ndarray:
    """Max filter over (2 k + 1)^2 windows, edges padded with the edge value."""
    if k <= 0:
        return a
    p = np.pad(a, k, mode="edge")
    n0, n1 = a.shape
    return np.max([p[i : i + n0, j : j + n1] for i in range(2 * k + 1) for j in range(2 * k + 1)], axis=0)


def pile_field(ps: PlanningScene) -> np.ndarray:
    """The pile's collision height field (image convention, m): the heightmap clipped at 0 and max-filtered."""
    assert ps.heightmap is not None
    return _max_filter(np.maximum(np.asarray(ps.heightmap, dtype=float), 0.0), ps.dilate_px)


def _add_object(parent: mujoco.MjsBody, class_name: str, prefix: str, pose: np.ndarray | None) -> None:
    """Attaches a class's body (hulls + visual) under ``parent`` via a frame at ``pose`` (None: identity)."""
    obj_spec = object_registry.load(class_name).load_spec()
    frame = parent.add_frame()
    if pose is not None:
        frame.pos = list(np.asarray(pose[:3], dtype=float))
        frame.quat = list(np.asarray(pose[3:], dtype=float))
    frame.attach_body(obj_spec.body(class_name), prefix, "")


def _set_bits(g: mujoco.MjsGeom, bits: tuple[int, int]) -> None:
    g.contype, g.conaffinity = bits


def build_planning_spec(ps: PlanningScene) -> mujoco.MjSpec:
    """The planning model's spec for a scene (see the module docstring for its collision bits)."""
    spec = scene.new_world_spec(ps.table_config, gripper=ps.gripper, collision=ps.collision)
    spec.modelname = "planning"
    if ps.shelf:
        shelf.add_shelf(spec, ps.shelf_config)
    for b in ps.boxes:
        spec.worldbody.add_geom(
            name=b.name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(b.half_size),
            pos=list(b.center),
            rgba=[0.5, 0.5, 0.8, 1.0],
        )
    if ps.heightmap is not None:
        hc = ps.heightmap_config or raycast.heightmap_config()
        hm = np.asarray(ps.heightmap, dtype=float)
        if hm.ndim != 2 or hm.shape[0] != hm.shape[1] or hm.shape[0] != hc.size:
            raise SceneError(f"heightmap must have shape ({hc.size}, {hc.size}), got {hm.shape}")
        # MuJoCo's height-field row 0 is the -y edge; the heightmap's row 0 is the +y edge.
        hf = pile_field(ps)[::-1]
        top = max(float(hf.max()), _EMPTY_PILE_HEIGHT)
        half = (hc.size - 1) / 2 * hc.resolution
        spec.add_hfield(
            name=PILE_GEOM,
            nrow=hc.size,
            ncol=hc.size,
            size=[half, half, top, 0.01],
            userdata=list((hf / top).ravel()),
        )
        spec.worldbody.add_geom(
            name=PILE_GEOM,
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname=PILE_GEOM,
            pos=[hc.center[0], hc.center[1], 0.0],
            rgba=[0.6, 0.6, 0.6, 0.5],
        )
    if ps.target_class is not None:
        if ps.T_world_target is None:
            raise SceneError("a target class needs its pose T_world_target")
        body = spec.worldbody.add_body(name=TARGET_BODY, mocap=True)
        body.pos = list(np.asarray(ps.T_world_target[:3], dtype=float))
        body.quat = list(np.asarray(ps.T_world_target[3:], dtype=float))
        _add_object(body, ps.target_class, f"{TARGET_BODY}/", None)
    for i, (cls, pose) in enumerate(ps.static_objects):
        _add_object(spec.worldbody, cls, f"static{i}/", np.asarray(pose, dtype=float))
    for i, (cls, pose) in enumerate(ps.pile_objects):
        _add_object(spec.worldbody, cls, f"{PILE_PREFIX}{i}/", np.asarray(pose, dtype=float))
    grip = spec.body("gripper/base")
    for cls in ps.attachable():
        holder = grip.add_body(name=f"holder/{cls}")
        _add_object(holder, cls, HELD_PREFIX, None)
    for g in spec.geoms:
        if not (g.contype or g.conaffinity):
            continue
        if is_robot_geom(g.name):
            _set_bits(g, ROBOT_PLAN_BITS)
        elif g.name.startswith(HELD_PREFIX):
            _set_bits(g, HELD_PLAN_BITS)
        else:
            _set_bits(g, ENV_PLAN_BITS)
        g.margin = DEFAULT_MARGIN
        g.gap = 0.0
    for name1, name2 in self_collision(ps.gripper, ps.collision).kept:
        spec.add_pair(geomname1=name1, geomname2=name2, margin=DEFAULT_MARGIN)
    return spec


def pile_heightmap(
    world: scene.World,
    d: mujoco.MjData,
    exclude: Sequence[int] = (),
    config: ConfigDict | None = None,
) -> np.ndarray:
    """The pile heightmap (:func:`sim.raycast.heightmap`) with the object instances ``exclude`` left out.

    The excluded instances are moved far away in a scratch copy of ``d``; ``d`` itself is not changed.
    """
    m = world.model
    scratch = mujoco.MjData(m)
    scratch.qpos[:] = d.qpos
    scratch.mocap_pos[:] = d.mocap_pos
    scratch.mocap_quat[:] = d.mocap_quat
    for k, i in enumerate(exclude):
        adr = world.object_qpos_adr[i]
        scratch.qpos[adr : adr + 7] = [100.0 + 2.0 * k, 100.0, 100.0, 1.0, 0.0, 0.0, 0.0]
    mujoco.mj_kinematics(m, scratch)
    return raycast.heightmap(m, scratch, config)
