"""The MuJoCo world: table, optional Panda with a suction gripper, objects with free joints, shelf and bin.

Everything is assembled with ``mujoco.MjSpec`` from the MJCF files under ``assets/`` and a ConfigDict; names
are resolved to ids once, in :class:`World`. Object instances are attached with the prefix ``obj<i>/`` so the
body of instance ``i`` of class ``c`` is ``obj<i>/<c>``.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import SceneError, unknown
from sim import objects as object_registry
from sim import panda_visual
from sim import robot as robot_lib
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, CollisionModel
from sim.grippers import GripperSpec
from sim.robot import STATIC_BITS


def default_config() -> ConfigDict:
    """Physics and layout of the world (metres, seconds, robot base at the origin, table top at z = 0)."""
    c = ConfigDict()
    c.timestep = 0.002
    c.integrator = "implicitfast"
    # Elliptic friction cones with impratio 10: with pyramidal cones, objects leaning on each other in a pile keep
    # creeping and many piles never pass the window settle test (docs/BENCHMARKS.md, "Pile generation").
    c.cone = "elliptic"
    c.impratio = 10.0
    c.friction = 0.7
    c.table_center = (0.4, 0.0)
    c.table_half_size = (0.7, 0.9, 0.025)
    # "box": a finite slab (objects can fall off); "plane": an infinite plane at z = 0 (collides as infinite,
    # drawn at the table's size). MJX's box-mesh contacts let resting objects slide; its plane-mesh ones match C.
    c.table_type = "box"
    c.max_contact_points = 8
    # Constraint solver caps (MuJoCo's defaults). Newton converges in a few iterations, so MuJoCo C rarely reaches
    # them; MJX batches the solver loop and runs until the slowest slot converges, so caps bound its cost.
    c.iterations = 100
    c.ls_iterations = 50
    return c


@dataclass(frozen=True)
class ObjectSlot:
    """One object instance placed in a world."""

    class_name: str
    pose: np.ndarray  # (7,) T_world_obj


@dataclass
class World:
    """A compiled world with ids resolved once.

    Attributes:
      model: The compiled MjModel.
      object_classes: Class name per object instance, (n,).
      object_bodies: Body id per object instance, (n,).
      object_qpos_adr: qpos address of each instance's free joint, (n,).
      object_dof_adr: qvel address of each instance's free joint, (n,).
      object_geoms: Collision geom ids per instance.
      gripper: The gripper, or None for a world without the robot.
      weld_ids: Equality id of the suction weld per instance, (n,) (empty without the robot).
      static_geoms: Geom ids of the table, shelf and bin.
      bin_geoms: Geom ids of the bin walls (empty without a bin).
    """

    model: mujoco.MjModel
    object_classes: tuple[str, ...]
    object_bodies: np.ndarray
    object_qpos_adr: np.ndarray
    object_dof_adr: np.ndarray
    object_geoms: tuple[np.ndarray, ...]
    gripper: GripperSpec | None
    weld_ids: np.ndarray
    static_geoms: np.ndarray
    bin_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def n_objects(self) -> int:
        """Number of object instances."""
        return len(self.object_classes)

    def object_poses(self, d: mujoco.MjData) -> np.ndarray:
        """Poses (n, 7) of all object instances, read from qpos."""
        idx = self.object_qpos_adr[:, None] + np.arange(7)[None, :]
        return d.qpos[idx].copy()

    def set_object_poses(self, d: mujoco.MjData, poses: np.ndarray, zero_velocity: bool = True) -> None:
        """Writes poses (n, 7) into qpos (and zeroes the objects' velocities)."""
        idx = self.object_qpos_adr[:, None] + np.arange(7)[None, :]
        d.qpos[idx] = poses
        if zero_velocity:
            d.qvel[self.object_dof_adr[:, None] + np.arange(6)[None, :]] = 0.0

    def object_of_geom(self, geom_id: int) -> int:
        """Instance index owning a geom, or -1."""
        body = self.model.geom_bodyid[geom_id]
        hits = np.flatnonzero(self.object_bodies == body)
        return int(hits[0]) if hits.size else -1


def _add_box(spec: mujoco.MjSpec, name: str, center, half, rgba, friction: float) -> None:
    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(center),
        rgba=list(rgba),
        contype=STATIC_BITS[0],
        conaffinity=STATIC_BITS[1],
        friction=[friction, 0.005, 0.0001],
        group=0,
    )


def new_world_spec(
    config: ConfigDict | None = None,
    gripper: GripperSpec | None = None,
    collision: CollisionModel = COLLISION_MODELS[DEFAULT_COLLISION_MODEL],
) -> mujoco.MjSpec:
    """An empty world spec with physics options, lights, the table and (if ``gripper``) the robot, whose links
    collide as ``collision`` (:func:`sim.robot.robot_spec`) and are drawn as the Panda's visual meshes
    (:func:`sim.panda_visual.use_link_visuals`; as their collision geoms where those are not built)."""
    c = config or default_config()
    spec = robot_lib.robot_spec(gripper, collision) if gripper is not None else mujoco.MjSpec()
    if gripper is not None:
        panda_visual.use_link_visuals(spec)
    spec.modelname = "reorientbot"
    spec.option.timestep = c.timestep
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{c.integrator.upper()}")
    spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{c.cone.upper()}")
    spec.option.impratio = c.impratio
    spec.option.iterations = c.iterations
    spec.option.ls_iterations = c.ls_iterations
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.add_numeric(name="max_contact_points", data=[c.max_contact_points])
    spec.worldbody.add_light(
        pos=[0.4, 0.0, 2.0],
        dir=[0.0, 0.0, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        diffuse=[0.7, 0.7, 0.7],
    )
    spec.worldbody.add_light(pos=[-0.6, -1.0, 1.5], dir=[0.6, 1.0, -1.0], diffuse=[0.3, 0.3, 0.3])
    tx, ty = c.table_center
    hx, hy, hz = c.table_half_size
    if c.table_type == "box":
        _add_box(spec, "table", (tx, ty, -hz), (hx, hy, hz), (0.55, 0.45, 0.35, 1.0), c.friction)
    elif c.table_type == "plane":
        spec.worldbody.add_geom(
            name="table",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[hx, hy, 0.05],
            pos=[tx, ty, 0.0],
            rgba=[0.55, 0.45, 0.35, 1.0],
            contype=STATIC_BITS[0],
            conaffinity=STATIC_BITS[1],
            friction=[c.friction, 0.005, 0.0001],
        )
    else:
        raise SceneError(unknown("table type", c.table_type, ("box", "plane")))
    if gripper is not None:
        # The base links stand on the table top; the first capsule reaches into it by design.
        spec.add_exclude(bodyname1="world", bodyname2="panda/link1")
    return spec


def add_bin(spec: mujoco.MjSpec, center, size: float, height: float, friction: float) -> list[str]:
    """Adds four thin walls of a square bin (inner side ``size``) around ``center``; returns their names."""
    cx, cy = center
    t = 0.01
    h = height / 2
    walls = {
        "bin/+x": ((cx + size / 2 + t, cy, h), (t, size / 2 + 2 * t, h)),
        "bin/-x": ((cx - size / 2 - t, cy, h), (t, size / 2 + 2 * t, h)),
        "bin/+y": ((cx, cy + size / 2 + t, h), (size / 2 + 2 * t, t, h)),
        "bin/-y": ((cx, cy - size / 2 - t, h), (size / 2 + 2 * t, t, h)),
    }
    for name, (pos, half) in walls.items():
        _add_box(spec, name, pos, half, (0.6, 0.6, 0.7, 0.3), friction)
    return list(walls)


def add_objects(
    spec: mujoco.MjSpec, slots: Sequence[ObjectSlot], gripper: GripperSpec | None, visuals: bool = True
) -> None:
    """Attaches one free body per slot (prefix ``obj<i>/``) and, with a gripper, one inactive suction weld each.

    ``visuals=False`` leaves out the visual meshes (for physics-only models, e.g. on MJX, where every mesh costs).
    """
    for i, slot in enumerate(slots):
        obj = object_registry.load(slot.class_name)
        frame = spec.worldbody.add_frame()
        child = obj.load_spec()
        if not visuals:
            child.delete(child.geom(f"{slot.class_name}/visual"))
            child.delete(child.mesh(f"{slot.class_name}/visual"))
        spec.attach(child, prefix=f"obj{i}/", frame=frame)
        body = spec.body(f"obj{i}/{slot.class_name}")
        body.pos = list(np.asarray(slot.pose[:3], dtype=float))
        body.quat = list(np.asarray(slot.pose[3:], dtype=float))
        body.add_freejoint(name=f"obj{i}/free")
        if gripper is not None:
            spec.add_equality(
                name=f"suction/obj{i}",
                type=mujoco.mjtEq.mjEQ_WELD,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1="gripper/base",
                name2=f"obj{i}/{slot.class_name}",
                active=False,
                solref=[0.004, 1.0],
                solimp=[0.99, 0.999, 0.001, 0.5, 2.0],
            )


def compile_world(
    spec: mujoco.MjSpec, slots: Sequence[ObjectSlot], gripper: GripperSpec | None, bin_names: Sequence[str] = ()
) -> World:
    """Compiles a spec built by the functions above and resolves names to ids."""
    try:
        m = spec.compile()
    except ValueError as e:
        raise SceneError(f"the world failed to compile: {e}") from e
    bodies = np.array([m.body(f"obj{i}/{s.class_name}").id for i, s in enumerate(slots)], dtype=int)
    joints = [m.joint(f"obj{i}/free").id for i in range(len(slots))]
    geoms = tuple(np.flatnonzero((m.geom_bodyid == b) & (m.geom_contype != 0)).astype(int) for b in bodies)
    static = np.flatnonzero((m.geom_bodyid == 0) & (m.geom_contype == STATIC_BITS[0])).astype(int)
    welds = (
        np.array([m.equality(f"suction/obj{i}").id for i in range(len(slots))], dtype=int)
        if gripper is not None
        else np.zeros(0, dtype=int)
    )
    return World(
        model=m,
        object_classes=tuple(s.class_name for s in slots),
        object_bodies=bodies,
        object_qpos_adr=np.array([m.jnt_qposadr[j] for j in joints], dtype=int),
        object_dof_adr=np.array([m.jnt_dofadr[j] for j in joints], dtype=int),
        object_geoms=geoms,
        gripper=gripper,
        weld_ids=welds,
        static_geoms=static,
        bin_geoms=np.array([m.geom(n).id for n in bin_names], dtype=int),
    )


def set_geoms_enabled(m: mujoco.MjModel, geom_ids: np.ndarray, enabled: bool) -> None:
    """Switches static geoms' collisions (and visibility) on or off in a compiled C model, e.g. to remove a bin."""
    m.geom_contype[geom_ids] = STATIC_BITS[0] if enabled else 0
    m.geom_conaffinity[geom_ids] = STATIC_BITS[1] if enabled else 0
    m.geom_rgba[geom_ids, 3] = 0.3 if enabled else 0.0


__all__ = [
    "ObjectSlot",
    "World",
    "add_bin",
    "add_objects",
    "compile_world",
    "default_config",
    "new_world_spec",
    "set_geoms_enabled",
]
