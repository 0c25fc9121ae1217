"""Collision checking on a *planning model*: what the robot knows about the world, compiled with MjSpec.

The planning model holds the Panda with its gripper, the table, the shelf (and any known static objects, e.g.
the row of objects already on the shelf), the pile as a height field built from a heightmap that excludes the
target object, the target object's convex hulls at its estimated pose, and, when an object is held, that
object's hulls rigidly attached to the gripper. A check is ``mj_kinematics`` + ``mj_collision`` with every
geom's (and pair's) margin set to the check's margin: a configuration is in collision iff MuJoCo reports a
contact with distance below the margin (some colliders also report contacts a little beyond it; those are
ignored).

Collision bits of the planning model (its own; the physics model's bits are in :mod:`sim.robot`):

====================  ========  ===========  ===========================================
role                  contype   conaffinity  collides with
====================  ========  ===========  ===========================================
robot links/gripper   1         2            environment, held object; not itself (*)
environment           2         5            robot, held object
held object           4         3            robot (not its own weld body), environment
====================  ========  ===========  ===========================================

(*) Robot self-collision goes through explicit ``<pair>`` elements, one per geom pair kept by
:func:`derive_self_collision`: from ``n_samples`` uniform random configurations, a pair is excluded if its
bodies are consecutive Panda links (joined by a joint: their conservative capsules overlap around the joint by
design), if it is in contact in (almost) every sample (``always_fraction``), or if it never comes within
``near_distance`` in any sample. Pairs on one rigid body (link7, flange and gripper are one weld body) are
never tested. The derivation is cached in ``assets/panda/self_collision_<gripper>.json`` (written by
``python -m plan.collision``); without the file it runs at start-up (deterministic: the file only saves start-up time).

MuJoCo never tests geoms of one weld body against each other, so the held object (a child body of the gripper)
is not tested against the gripper and link7, to which it is rigidly fixed; it is tested against everything
else. The robot's first two links stand on (in) the table: ``world``-``panda/link1`` is excluded, and
``panda/link0`` shares the world's weld body, as in the physics model.
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import SceneError
from rbcore.geometry import pose_mul
from rbcore.paths import panda_dir
from sim import objects as object_registry
from sim import raycast, scene, shelf
from sim.grippers import DEFAULT_GRIPPER, GRIPPERS, GripperSpec
from sim.robot import JOINT_LIMITS, N_JOINTS, joint_qpos_adr, robot_spec

ROBOT_PLAN_BITS = (1, 2)
ENV_PLAN_BITS = (2, 5)
HELD_PLAN_BITS = (4, 3)

DEFAULT_MARGIN = 0.005
PILE_GEOM = "pile"
PILE_PREFIX = "pile"  # pile object i's geoms are named pile<i>/...
TARGET_BODY = "target"
_HELD_PREFIX = "held/"
_EMPTY_PILE_HEIGHT = 1e-4  # a height field needs a positive elevation range


def self_collision_path(gripper: GripperSpec) -> Path:
    """The cached self-collision derivation of a gripper: ``assets/panda/self_collision_<gripper>.json``."""
    return panda_dir() / f"self_collision_{gripper.name}.json"


@dataclass(frozen=True)
class SelfCollision:
    """Robot self-collision pairs derived by sampling.

    Attributes:
      gripper: Gripper name.
      kept: Geom-name pairs tested for self-collision.
      adjacent: Excluded: geoms of consecutive Panda links.
      always: Excluded: in contact in at least ``always_fraction`` of the samples.
      never: Excluded: never within ``near_distance`` in any sample.
      hit_fraction: Fraction of samples in contact, per kept pair (same order as ``kept``).
      n_samples, seed, near_distance, always_fraction: The derivation's parameters.
    """

    gripper: str
    kept: tuple[tuple[str, str], ...]
    adjacent: tuple[tuple[str, str], ...]
    always: tuple[tuple[str, str], ...]
    never: tuple[tuple[str, str], ...]
    hit_fraction: tuple[float, ...]
    n_samples: int
    seed: int
    near_distance: float
    always_fraction: float

    def to_json(self) -> dict:
        """A JSON-serialisable dict."""
        return {
            "gripper": self.gripper,
            "generated_by": "plan.collision.derive_self_collision (python -m plan.collision)",
            "n_samples": self.n_samples,
            "seed": self.seed,
            "near_distance": self.near_distance,
            "always_fraction": self.always_fraction,
            "kept": [[a, b, round(f, 5)] for (a, b), f in zip(self.kept, self.hit_fraction, strict=True)],
            "adjacent": [list(p) for p in self.adjacent],
            "always": [list(p) for p in self.always],
            "never": [list(p) for p in self.never],
        }

    @staticmethod
    def from_json(raw: dict) -> SelfCollision:
        """Inverse of :meth:`to_json`."""
        return SelfCollision(
            gripper=raw["gripper"],
            kept=tuple((a, b) for a, b, _ in raw["kept"]),
            adjacent=tuple(tuple(p) for p in raw["adjacent"]),
            always=tuple(tuple(p) for p in raw["always"]),
            never=tuple(tuple(p) for p in raw["never"]),
            hit_fraction=tuple(float(f) for _, _, f in raw["kept"]),
            n_samples=int(raw["n_samples"]),
            seed=int(raw["seed"]),
            near_distance=float(raw["near_distance"]),
            always_fraction=float(raw["always_fraction"]),
        )


def _robot_geom(name: str) -> bool:
    return name.startswith(("panda/", "gripper/"))


def derive_self_collision(
    gripper: GripperSpec = GRIPPERS[DEFAULT_GRIPPER],
    n_samples: int = 20_000,
    seed: int = 0,
    near_distance: float = 0.02,
    always_fraction: float = 0.99,
) -> SelfCollision:
    """Classifies the robot's geom pairs by sampling uniform random configurations (see the module docstring).

    Args:
      gripper: Gripper variant.
      n_samples: Number of configurations.
      seed: Seed of the ``np.random.Generator`` drawing them.
      near_distance: A pair that never comes closer than this (m) is excluded as "never".
      always_fraction: A pair in contact in at least this fraction of samples is excluded as "always".
    """
    spec = robot_spec(gripper)
    for g in spec.geoms:
        if g.contype or g.conaffinity:
            g.contype, g.conaffinity = 1, 1
    m = spec.compile()
    d = mujoco.MjData(m)
    # Parent filtering off, so that consecutive links are measured too (they are excluded by name below).
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    m.geom_margin[:] = near_distance
    adr = joint_qpos_adr(m)
    rng = np.random.default_rng(seed)
    qs = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n_samples, N_JOINTS))
    hit = np.zeros((m.ngeom, m.ngeom), dtype=np.int64)
    near = np.zeros((m.ngeom, m.ngeom), dtype=np.int64)
    for q in qs:
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        n = d.ncon
        if n == 0:
            continue
        g = np.sort(d.contact.geom[:n], axis=1)
        dist = d.contact.dist[:n]
        near_pairs = np.unique(g, axis=0)
        near[near_pairs[:, 0], near_pairs[:, 1]] += 1
        hit_pairs = np.unique(g[dist < 0], axis=0)
        if len(hit_pairs):
            hit[hit_pairs[:, 0], hit_pairs[:, 1]] += 1
    names = [m.geom(i).name for i in range(m.ngeom)]
    body_names = [m.body(m.geom_bodyid[i]).name for i in range(m.ngeom)]
    links = {f"panda/link{i}": i for i in range(N_JOINTS + 1)}
    kept, adjacent, always, never, frac = [], [], [], [], []
    candidates = [i for i in range(m.ngeom) if m.geom_contype[i] and _robot_geom(names[i])]
    for a, b in itertools.combinations(candidates, 2):
        if m.body_weldid[m.geom_bodyid[a]] == m.body_weldid[m.geom_bodyid[b]]:
            continue
        pair = (names[a], names[b])
        la, lb = links.get(body_names[a]), links.get(body_names[b])
        if la is not None and lb is not None and abs(la - lb) == 1:
            adjacent.append(pair)
        elif hit[a, b] >= always_fraction * n_samples:
            always.append(pair)
        elif near[a, b] == 0:
            never.append(pair)
        else:
            kept.append(pair)
            frac.append(float(hit[a, b]) / n_samples)
    return SelfCollision(
        gripper=gripper.name,
        kept=tuple(kept),
        adjacent=tuple(adjacent),
        always=tuple(always),
        never=tuple(never),
        hit_fraction=tuple(frac),
        n_samples=n_samples,
        seed=seed,
        near_distance=near_distance,
        always_fraction=always_fraction,
    )


@functools.lru_cache(maxsize=8)
def self_collision(gripper: GripperSpec = GRIPPERS[DEFAULT_GRIPPER]) -> SelfCollision:
    """The self-collision pairs of a gripper: from the cached JSON if present, else derived now (cached)."""
    path = self_collision_path(gripper)
    if path.is_file():
        return SelfCollision.from_json(json.loads(path.read_text()))
    return derive_self_collision(gripper)


def write_self_collision_files(grippers: Sequence[GripperSpec] = tuple(GRIPPERS.values())) -> list[Path]:
    """Derives and writes ``assets/panda/self_collision_<gripper>.json`` per gripper; returns the paths."""
    paths = []
    for g in grippers:
        path = self_collision_path(g)
        path.write_text(json.dumps(derive_self_collision(g).to_json(), indent=1) + "\n")
        paths.append(path)
    self_collision.cache_clear()
    return paths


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
        (:meth:`CollisionChecker.ignore_pile`).
      shelf: Whether to add the shelf; ``shelf_config`` is its config (:func:`sim.shelf.default_config`).
      boxes: Extra static boxes.
      held_classes: Classes that can be attached without a rebuild (the target class is always included).
      table_config: World layout (:func:`sim.scene.default_config` if None).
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


def _pile_field(ps: PlanningScene) -> np.ndarray:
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
    spec = scene.new_world_spec(ps.table_config, gripper=ps.gripper)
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
        hf = _pile_field(ps)[::-1]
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
        _add_object(holder, cls, _HELD_PREFIX, None)
    for g in spec.geoms:
        if not (g.contype or g.conaffinity):
            continue
        if _robot_geom(g.name):
            _set_bits(g, ROBOT_PLAN_BITS)
        elif g.name.startswith(_HELD_PREFIX):
            _set_bits(g, HELD_PLAN_BITS)
        else:
            _set_bits(g, ENV_PLAN_BITS)
        g.margin = DEFAULT_MARGIN
        g.gap = 0.0
    for name1, name2 in self_collision(ps.gripper).kept:
        spec.add_pair(geomname1=name1, geomname2=name2, margin=DEFAULT_MARGIN)
    return spec


class CollisionReport(NamedTuple):
    """The outcome of one check.

    Attributes:
      valid: No joint out of limits and no contact within the margin.
      pairs: Geom-name pairs in contact (within the margin), sorted, unique.
      min_distance: Smallest contact distance (m; negative = penetration); inf without contacts.
      out_of_limits: Indices of joints outside their limits.
      margin: The margin the check used (m).
    """

    valid: bool
    pairs: tuple[tuple[str, str], ...]
    min_distance: float
    out_of_limits: tuple[int, ...]
    margin: float


class CollisionChecker:
    """Validity of robot configurations in a :class:`PlanningScene`.

    Owns one planning MjModel/MjData. Not thread-safe (one checker per thread).

    Args:
      planning_scene: What to collide against.
      margin: Default clearance (m) every check demands; ``check(q, margin=0)`` tests touching only, and a
        negative per-check margin tolerates penetration up to its magnitude.
    """

    def __init__(self, planning_scene: PlanningScene, margin: float = DEFAULT_MARGIN):
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        self.margin = float(margin)
        self.n_checks = 0
        self._held: tuple[str, np.ndarray] | None = None
        self._build(planning_scene)

    def _build(self, ps: PlanningScene) -> None:
        self.scene = ps
        self.model = build_planning_spec(ps).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = joint_qpos_adr(m)
        self._contiguous = bool(np.array_equal(self._qadr, np.arange(self._qadr[0], self._qadr[0] + N_JOINTS)))
        self._q0 = int(self._qadr[0])
        self._names = [m.geom(i).name for i in range(m.ngeom)]
        self._contype = m.geom_contype.copy()
        self._conaff = m.geom_conaffinity.copy()
        self._tcp_site = m.site("gripper/tcp").id
        self._grip_body = m.body("gripper/base").id
        self._held_geoms: dict[str, np.ndarray] = {}
        self._holder: dict[str, int] = {}
        for cls in ps.attachable():
            body = m.body(f"{_HELD_PREFIX}{cls}").id
            self._held_geoms[cls] = np.flatnonzero((m.geom_bodyid == body) & (self._contype != 0))
            self._holder[cls] = m.body(f"holder/{cls}").id
            self._enable(self._held_geoms[cls], False)
        self._target_geoms = np.zeros(0, dtype=int)
        self._target_mocap = -1
        if ps.target_class is not None:
            tb = m.body(f"{TARGET_BODY}/{ps.target_class}").id
            self._target_geoms = np.flatnonzero((m.geom_bodyid == tb) & (self._contype != 0))
            self._target_mocap = int(m.body_mocapid[m.body(TARGET_BODY).id])
        self._pile_geoms = np.array(
            [
                i
                for i, n in enumerate(self._names)
                if self._contype[i] and (n == PILE_GEOM or (n.startswith(PILE_PREFIX) and "/" in n))
            ],
            dtype=int,
        )
        self._pile_ignored = False
        self._hf: tuple[np.ndarray, float, float, float] | None = None
        if ps.heightmap is not None:  # the height field as built (dilated), image convention
            hc = ps.heightmap_config or raycast.heightmap_config()
            xs, ys = raycast.heightmap_grid(hc)
            self._hf = (_pile_field(ps), float(xs[0]), float(ys[0]), float(hc.resolution))
        self._applied_margin = -1.0
        self._apply_margin(self.margin)
        if self._held is not None:
            self.attach(*self._held)

    def surface_height(self, x: float, y: float) -> float:
        """Height (m) of what the robot knows at world (x, y): the table top (0), or the pile's height field there.

        A cheap pre-test for poses whose TCP point would lie inside the table or the pile (no IK can fix those).
        """
        if self._hf is None:
            return 0.0
        hf, x0, y0, res = self._hf
        col, row = round((x - x0) / res), round((y0 - y) / res)
        if 0 <= row < hf.shape[0] and 0 <= col < hf.shape[1]:
            return float(hf[row, col])
        return 0.0

    def _enable(self, geoms: np.ndarray, on: bool) -> None:
        self.model.geom_contype[geoms] = self._contype[geoms] if on else 0
        self.model.geom_conaffinity[geoms] = self._conaff[geoms] if on else 0

    def _apply_margin(self, margin: float) -> None:
        # A negative margin tolerates that much penetration: contacts are detected at 0 and counted below it.
        margin = max(margin, 0.0)
        if margin != self._applied_margin:
            self.model.geom_margin[:] = margin
            self.model.pair_margin[:] = margin
            self._applied_margin = margin

    # ---------------------------------------------------------------- scene changes

    @property
    def held(self) -> str | None:
        """Class of the held object, or None."""
        return None if self._held is None else self._held[0]

    def attach(self, object_class: str, T_tcp_obj: np.ndarray) -> None:
        """Holds an object: its hulls ride rigidly on the gripper at ``T_tcp_obj`` (7,) from then on.

        A class not in ``scene.attachable()`` is added by rebuilding the planning model (slower, once).
        """
        T_tcp_obj = np.asarray(T_tcp_obj, dtype=float)
        if T_tcp_obj.shape != (7,):
            raise ValueError(f"T_tcp_obj must have shape (7,), got {T_tcp_obj.shape}")
        if object_class not in self._held_geoms:
            object_registry.load(object_class)  # raises AssetError listing the known classes
            self._held = None
            self._build(replace(self.scene, held_classes=(*self.scene.held_classes, object_class)))
        self.detach()
        m = self.model
        T_base_tcp = np.concatenate([m.site_pos[self._tcp_site], m.site_quat[self._tcp_site]])
        T_base_obj = pose_mul(T_base_tcp, T_tcp_obj)
        holder = self._holder[object_class]
        m.body_pos[holder] = T_base_obj[:3]
        m.body_quat[holder] = T_base_obj[3:]
        self._enable(self._held_geoms[object_class], True)
        self._held = (object_class, T_tcp_obj.copy())

    def detach(self) -> None:
        """Releases the held object, if any."""
        if self._held is not None:
            self._enable(self._held_geoms[self._held[0]], False)
        self._held = None

    def ignore_pile(self, ignored: bool) -> None:
        """Leaves the pile (its objects' hulls and height field) out of the checks, or puts it back."""
        if ignored != self._pile_ignored:
            self._enable(self._pile_geoms, not ignored)
            self._pile_ignored = ignored

    def set_target_pose(self, T_world_target: np.ndarray | None) -> None:
        """Moves the target's hulls to a new (7,) pose, or removes them from the checks (None)."""
        if self._target_mocap < 0:
            raise SceneError("this planning scene has no target object")
        if T_world_target is None:
            self._enable(self._target_geoms, False)
            return
        T = np.asarray(T_world_target, dtype=float)
        self.data.mocap_pos[self._target_mocap] = T[:3]
        self.data.mocap_quat[self._target_mocap] = T[3:]
        self._enable(self._target_geoms, True)

    # ---------------------------------------------------------------- checks

    def _collide(self, q: np.ndarray, margin: float | None) -> int:
        """Number of contacts closer than the margin (MuJoCo may also report some a little farther)."""
        used = self.margin if margin is None else margin
        self._apply_margin(used)
        d = self.data
        if self._contiguous:
            d.qpos[self._q0 : self._q0 + N_JOINTS] = q
        else:
            d.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        self.n_checks += 1
        n = d.ncon
        if n == 0:
            return 0
        return int(np.count_nonzero(d.contact.dist[:n] < used))

    def is_valid(self, q: np.ndarray, margin: float | None = None) -> bool:
        """Whether q (7,) is within the limits and collision-free with ``margin`` (default: the checker's)."""
        q = np.asarray(q, dtype=float)
        if np.any(q < JOINT_LIMITS[:, 0]) or np.any(q > JOINT_LIMITS[:, 1]):
            return False
        return self._collide(q, margin) == 0

    def is_valid_unbounded(self, q: np.ndarray, margin: float | None = None) -> bool:
        """Collision test only (no limit test), for states the caller keeps within bounds (the planner)."""
        return self._collide(q, margin) == 0

    def check(self, q: np.ndarray, margin: float | None = None) -> CollisionReport:
        """Full report for q (7,): colliding pairs by name, smallest contact distance, joints off limits."""
        q = np.asarray(q, dtype=float)
        used = self.margin if margin is None else float(margin)
        out = tuple(int(i) for i in np.flatnonzero((q < JOINT_LIMITS[:, 0]) | (q > JOINT_LIMITS[:, 1])))
        n_close = self._collide(q, used)
        d = self.data
        close = d.contact.dist[: d.ncon] < used
        geoms = d.contact.geom[: d.ncon][close].tolist()
        pairs = sorted({tuple(sorted((self._names[a], self._names[b]))) for a, b in geoms})
        min_dist = float(d.contact.dist[: d.ncon][close].min()) if n_close else float("inf")
        return CollisionReport(
            valid=not out and n_close == 0,
            pairs=tuple(pairs),
            min_distance=min_dist,
            out_of_limits=out,
            margin=used,
        )

    def first_invalid_on_segment(
        self, q0: np.ndarray, q1: np.ndarray, max_step: float, margin: float | None = None
    ) -> float | None:
        """Checks the straight joint-space segment q0 -> q1 at steps of at most ``max_step`` rad per joint.

        Returns:
          None if every sample (both ends included) is valid, else the interpolation parameter in [0, 1]
          of the first invalid sample found.
        """
        q0 = np.asarray(q0, dtype=float)
        q1 = np.asarray(q1, dtype=float)
        n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / max_step)))
        for t in np.linspace(0.0, 1.0, n + 1):
            if not self.is_valid(q0 + t * (q1 - q0), margin):
                return float(t)
        return None

    def path_valid(self, path: np.ndarray, max_step: float, margin: float | None = None) -> int | None:
        """Densely checks a path (k, 7); returns the first bad segment's index, or None if all are valid."""
        path = np.asarray(path, dtype=float)
        if len(path) == 1:
            return None if self.is_valid(path[0], margin) else 0
        for i in range(len(path) - 1):
            if self.first_invalid_on_segment(path[i], path[i + 1], max_step, margin) is not None:
                return i
        return None

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        """(7,) world pose of ``gripper/tcp`` at q (kinematics of the planning model)."""
        d = self.data
        d.qpos[self._qadr] = np.asarray(q, dtype=float)
        mujoco.mj_kinematics(self.model, d)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._tcp_site])
        return np.concatenate([d.site_xpos[self._tcp_site], quat])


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


def main() -> None:
    """Writes the self-collision files (``python -m plan.collision``)."""
    for path in write_self_collision_files():
        print(path)


if __name__ == "__main__":
    main()
