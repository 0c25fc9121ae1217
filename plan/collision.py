"""Collision checking of robot configurations on the planning model (:mod:`plan.planning_scene`).

A check is ``mj_kinematics`` + ``mj_collision`` with every geom's (and pair's) margin set to the check's margin: a
configuration is in collision iff MuJoCo reports a contact with distance below the margin (some colliders also
report contacts a little beyond it; those are ignored). The checker owns the compiled planning model and changes
it in place between checks (the held object, the target's pose, the pile left out), which is what the planners
and primitives query thousands of times per plan; the scene's description and compilation live in
:mod:`plan.planning_scene`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import replace
from typing import NamedTuple

import mujoco
import numpy as np

from plan.planning_scene import (
    DEFAULT_MARGIN,
    HELD_PREFIX,
    PILE_GEOM,
    PILE_PREFIX,
    TARGET_BODY,
    PlanningScene,
    build_planning_spec,
    pile_field,
)
from plan.self_collision_pairs import gripper_target_contacts, is_gripper_geom
from rbcore.errors import SceneError, require_finite
from rbcore.geometry import pose_mul
from sim import objects as object_registry
from sim import raycast
from sim.robot import JOINT_LIMITS, N_JOINTS, joint_qpos_adr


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
            body = m.body(f"{HELD_PREFIX}{cls}").id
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
        # Geoms of the gripper (not the arm's links, not a held object): what may touch the target at the end of an
        # approach (:meth:`spare_gripper`).
        self._is_gripper = np.array([is_gripper_geom(n) for n in self._names], dtype=bool)
        self._is_target = np.zeros(m.ngeom, dtype=bool)
        self._is_target[self._target_geoms] = True
        self._gripper_spared = False
        self._hf: tuple[np.ndarray, float, float, float] | None = None
        if ps.heightmap is not None:  # the height field as built (dilated), image convention
            hc = ps.heightmap_config or raycast.heightmap_config()
            xs, ys = raycast.heightmap_grid(hc)
            self._hf = (pile_field(ps), float(xs[0]), float(ys[0]), float(hc.resolution))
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
        require_finite("the target pose", T)
        self.data.mocap_pos[self._target_mocap] = T[:3]
        self.data.mocap_quat[self._target_mocap] = T[3:]
        self._enable(self._target_geoms, True)

    @contextlib.contextmanager
    def spare_gripper(self) -> Iterator[None]:
        """Within the block, contacts between the gripper's geoms and the target's hulls are not counted; the arm's
        links stay checked against the target, and everything else as before.

        The end of a pick's approach: the cup has to meet the target's convex hulls, which stand proud of the
        object's surface, while a link that strikes the target there would push it away from the cup.
        """
        before = self._gripper_spared
        self._gripper_spared = True
        try:
            yield
        finally:
            self._gripper_spared = before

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
        if d.ncon == 0:
            return 0
        return int(np.count_nonzero(self._counted(used)))

    def _counted(self, used: float) -> np.ndarray:
        """(ncon,) which of the last check's contacts count: closer than ``used``, less the gripper-target pairs
        while the gripper is spared."""
        d = self.data
        close = d.contact.dist[: d.ncon] < used
        if self._gripper_spared:
            close &= ~gripper_target_contacts(d.contact.geom[: d.ncon], self._is_gripper, self._is_target)
        return close

    def is_valid(self, q: np.ndarray, margin: float | None = None) -> bool:
        """Whether q (7,) is within the limits and collision-free with ``margin`` (default: the checker's)."""
        q = np.asarray(q, dtype=float)
        # Written so that NaN fails it: a NaN configuration is not valid (the collision test would pass it).
        if not (np.all(q >= JOINT_LIMITS[:, 0]) and np.all(q <= JOINT_LIMITS[:, 1])):
            return False
        return self._collide(q, margin) == 0

    def is_valid_unbounded(self, q: np.ndarray, margin: float | None = None) -> bool:
        """Collision test only (no limit test), for states the caller keeps within bounds (the planner)."""
        return self._collide(q, margin) == 0

    def check(self, q: np.ndarray, margin: float | None = None) -> CollisionReport:
        """Full report for q (7,): colliding pairs by name, smallest contact distance, joints off limits.

        Raises PlanError for non-finite joint values."""
        q = np.asarray(q, dtype=float)
        require_finite("joint values", q)
        used = self.margin if margin is None else float(margin)
        out = tuple(int(i) for i in np.flatnonzero((q < JOINT_LIMITS[:, 0]) | (q > JOINT_LIMITS[:, 1])))
        n_close = self._collide(q, used)
        d = self.data
        close = self._counted(used)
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
