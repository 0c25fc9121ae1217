"""Motion primitives of the pick-reorient-place pipeline, planned on a :class:`plan.collision.CollisionChecker`.

* **pick**: pre-grasp ``pregrasp_distance`` back along the surface normal (IK, collision-free with margin),
  straight-line approach to the surface (pressed ``press`` into it so the cup seals), suction on, straight
  lift by ``lift_height`` in world z with the object attached.
* **put**: the object is carried (RRT-Connect, object attached) to a pre-put pose, ``offset`` away from the
  put pose, then moved in a straight line to the put pose and released; the gripper retreats along the same
  line. Two instances: *place* (the goal pose on the shelf; pre-place ``preplace_distance`` out of the opening)
  and *reorient* (a pose ``reorient_clearance`` above the table; pre-put ``reorient_above`` higher up).

Each primitive plans one motion; :mod:`plan.transport` composes a pick and a put, with the RRT-Connect paths
between them, into one plan.

Cheap tests come before costly ones: a grasp whose suction axis points back at the robot base is rejected
before any IK (:func:`reachable_approach`); a grasp axis without a collision-free free-yaw pre-grasp is not
tried at fixed yaws (:func:`pregrasp_axis_feasible`); picks and puts are cached per planning context, so the
many (grasp, pose) combinations of a reorientation search plan each pick and each put once.

Straight-line motions are chains of full-pose IK solutions ``cartesian_step`` apart, each seeded by the previous one
(a jump of more than ``max_joint_step`` rejects the line), checked segment by segment. Contact is expected at the
ends of some lines, so: in the last ``contact_free`` m of an approach the gripper may touch the target (the arm's
links may not: a link that strikes the target pushes it off the cup); a lift is checked for the robot at margin 0
and, from ``lift_free`` m on, for the held object with ``lift_penetration`` m of penetration tolerated (an object
wedged in a pile starts in contact with its neighbours, and drags past them; the original tolerated 1-2 cm and
checked no lift at all). The held object's first ``lift_free`` = 0.15 m are not checked, on the true geometry as on
the pile's 2.5-D height field (whose columns make the space under and beside the neighbours solid): the suction lift
pulls the object out of its pile, pushing neighbours aside.
Other lines are checked with margin 0, free space (RRT) with the checker's margin.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field, replace

import numpy as np
from ml_collections import ConfigDict

from plan.collision import CollisionChecker
from plan.ik import IKResult, IKSolver
from plan.planner import MotionPlanner, PlanResult
from plan.planning_scene import PlanningScene
from rbcore.geometry import axis_angle_to_quat, pose_inv, pose_mul, rotate

Z_AXIS = np.array([0.0, 0.0, 1.0])


def default_config() -> ConfigDict:
    """Distances (m), IK and planning effort of the primitives."""
    c = ConfigDict()
    c.pregrasp_distance = 0.10
    c.press = 0.002
    c.seek = 0.10  # m, further drive along the suction axis at execution until the cup touches (original: 8-12 cm)
    c.lift_height = 0.20
    c.lift_free = 0.15  # m of the lift not checked for the held object (see the module docstring)
    c.lift_penetration = 0.01  # m of the held object's penetration tolerated along the lift
    # "all": a pick is checked against everything known; "static": its pre-grasp, approach and lift only against
    # the table, shelf and row, with pick_penetration (approach) and lift_penetration tolerated: the original
    # work's leniency, which its direct filter used (the pile's objects are pushed aside at execution).
    c.pick_checks = "all"
    c.pick_penetration = 0.0
    c.contact_free = 0.05  # convex hulls of concave objects stand a few cm proud of the visual surface
    c.preplace_distance = 0.30
    c.reorient_above = 0.10
    c.reorient_clearance = 0.02
    c.cartesian_step = 0.02
    c.max_joint_step = 0.25  # rad per Cartesian step
    c.line_check_step = 0.01  # rad, check resolution along straight lines
    # More restarts did not raise the pipeline's success (docs/BENCHMARKS.md, "The heuristic pipeline end to end");
    # each failing IK costs every restart.
    c.ik_restarts = 4
    c.min_outward_approach = -0.5  # cos; grasps approached more steeply towards the robot base are not tried
    c.extra_yaws = (np.pi / 2, -np.pi / 2, np.pi)
    c.rrt_time_limit = 1.0  # s per RRT-Connect query
    c.max_transport_candidates = 4  # complete (RRT-planned) attempts per transport call
    return c


PICK_CHECKS = ("all", "static")


def with_restarts(config: ConfigDict, ik_restarts: int) -> ConfigDict:
    """A copy of a primitives config (:func:`default_config`) with ``ik_restarts`` IK restarts."""
    c = config.copy_and_resolve_references()
    c.ik_restarts = int(ik_restarts)
    return c


@dataclass
class MotionContext:
    """What the primitives plan with.

    Attributes:
      checker: Collision checker of the current planning scene (target class = the manipulated object).
      ik: IK solver of the same gripper.
      planner: RRT-Connect on ``checker``.
      rng: Seeds IK restarts and RRT queries.
      config: :func:`default_config`.
      target_class: Class of the manipulated object.
      n_rrt: RRT queries issued (for the statistics).
      rrt_times: Wall-clock seconds of each RRT query.
      put_cache: Put plans by (put pose, grasp, offset, free yaw): the put side of a grasp does not depend on
        where the object comes from, so it is planned once (valid while the static scene is unchanged).
      pick_cache: Pick plans by (object pose, grasp, free yaw): a pick does not depend on where the object goes
        (valid while the planning scene is unchanged).
      axis_cache: Whether a grasp axis has a collision-free pre-grasp for some yaw, by (object pose, grasp).
      last_failure: The last stage (:data:`plan.transport.TRANSPORT_STAGES`) an uncached pick or put plan entered:
        where it failed, when it failed.
    """

    checker: CollisionChecker
    ik: IKSolver
    planner: MotionPlanner
    rng: np.random.Generator
    config: ConfigDict
    target_class: str
    n_rrt: int = 0
    rrt_times: list[float] = field(default_factory=list)
    put_cache: dict[bytes, PutPlan | None] = field(default_factory=dict)
    pick_cache: dict[bytes, PickPlan | None] = field(default_factory=dict)
    axis_cache: dict[bytes, bool] = field(default_factory=dict)
    last_failure: str = ""

    @classmethod
    def for_scene(
        cls,
        scene: PlanningScene,
        rng: np.random.Generator,
        config: ConfigDict | None = None,
        margin: float | None = None,
        put_cache: dict[bytes, PutPlan | None] | None = None,
    ) -> MotionContext:
        """The motion stack of a planning scene: its checker (``margin``: the checker's default if None), an IK
        solver of the scene's gripper and RRT-Connect on the checker.

        Args:
          scene: The planning scene (its target class is the manipulated object).
          rng: Seeds IK restarts and RRT queries.
          config: :func:`default_config` if None.
          margin: Collision margin (m) of the checker.
          put_cache: Put plans carried over from an earlier context of the same static scene.
        """
        checker = CollisionChecker(scene) if margin is None else CollisionChecker(scene, margin=margin)
        return cls(
            checker=checker,
            ik=IKSolver(scene.gripper),
            planner=MotionPlanner(checker),
            rng=rng,
            config=config or default_config(),
            target_class=scene.target_class or "",
            put_cache={} if put_cache is None else put_cache,
        )

    def with_restarts(self, ik_restarts: int) -> MotionContext:
        """The same scene, IK, planner, generator and RRT log, searched with ``ik_restarts`` IK restarts.

        Only the plans found are carried over from this context's caches: a pick or put that failed with less IK
        effort may plan with more.
        """
        return replace(
            self,
            config=with_restarts(self.config, ik_restarts),
            n_rrt=0,
            put_cache={k: v for k, v in self.put_cache.items() if v is not None},
            pick_cache={k: v for k, v in self.pick_cache.items() if v is not None},
            axis_cache={k: v for k, v in self.axis_cache.items() if v},
            last_failure="",
        )

    def rrt(self, q_start: np.ndarray, q_goal: np.ndarray) -> PlanResult:
        """One seeded RRT-Connect query in the checker's current state."""
        seed = int(self.rng.integers(0, 2**31 - 1))
        r = self.planner.plan(q_start, q_goal, seed=seed, time_limit=float(self.config.rrt_time_limit))
        self.n_rrt += 1
        self.rrt_times.append(r.planning_time)
        return r


@dataclass(frozen=True)
class PickPlan:
    """Reaching, approaching and lifting an object.

    Attributes:
      T_obj_tcp: (7,) full grasp pose (yaw included) in the object frame.
      q_pregrasp: (7,) pre-grasp configuration.
      approach: (k, 7) straight line pre-grasp -> grasp (pressed into the surface).
      lift: (k, 7) straight line up from the grasp.
      T_tcp_obj: (7,) the object in the TCP frame once held (as planned).
    """

    T_obj_tcp: np.ndarray
    q_pregrasp: np.ndarray
    approach: np.ndarray
    lift: np.ndarray
    T_tcp_obj: np.ndarray


@dataclass(frozen=True)
class PutPlan:
    """Bringing a held object from its pre-put to its put pose.

    Attributes:
      T_tcp_obj: (7,) the held object in the TCP frame.
      q_preput: (7,) pre-put configuration.
      insert: (k, 7) straight line pre-put -> put.
    """

    T_tcp_obj: np.ndarray
    q_preput: np.ndarray
    insert: np.ndarray


def translate_world(T: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Pose T (7,) moved by a world-frame offset (3,)."""
    out = np.asarray(T, dtype=float).copy()
    out[:3] += offset
    return out


def translate_local(T: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Pose T (7,) moved by an offset (3,) expressed in its own frame."""
    out = np.asarray(T, dtype=float).copy()
    out[:3] += rotate(out[3:], offset)
    return out


def yawed(T: np.ndarray, angle: float) -> np.ndarray:
    """Pose T (7,) turned by ``angle`` about its own z axis."""
    return pose_mul(T, np.array([0.0, 0.0, 0.0, *axis_angle_to_quat(Z_AXIS, angle)]))


def set_checker_state(ctx: MotionContext, T_world_target: np.ndarray | None, T_tcp_obj: np.ndarray | None) -> None:
    """Target hulls at a pose (or removed) and the object attached (or not)."""
    ctx.checker.set_target_pose(T_world_target)
    if T_tcp_obj is None:
        ctx.checker.detach()
    else:
        ctx.checker.attach(ctx.target_class, T_tcp_obj)


def straight_line(ctx: MotionContext, q_start: np.ndarray, T_world_tcp_end: np.ndarray) -> np.ndarray | None:
    """Joint path (k, 7) moving the TCP on a straight line, constant orientation, from FK(q_start) to an end pose.

    Returns None if an IK step fails or jumps (a branch change).
    """
    c = ctx.config
    T0 = ctx.ik.fk(q_start)
    p0, p1 = T0[:3], np.asarray(T_world_tcp_end[:3], dtype=float)
    n = max(1, int(np.ceil(np.linalg.norm(p1 - p0) / c.cartesian_step)))
    path = [np.asarray(q_start, dtype=float)]
    for k in range(1, n + 1):
        T = np.concatenate([p0 + (p1 - p0) * k / n, T_world_tcp_end[3:]])
        r = ctx.ik.solve(T, q_init=path[-1], max_restarts=0)
        if not r.converged or np.max(np.abs(r.q - path[-1])) > c.max_joint_step:
            return None
        path.append(r.q)
    return np.array(path)


def reachable_approach(T_world_tcp: np.ndarray, min_outward: float) -> bool:
    """Cheap pre-filter before IK: the suction axis of a TCP pose (7,) does not point back at the robot base.

    A grasp approached towards the base (from beyond the object) needs the wrist beyond the object, turned
    back: out of the Panda's reach at table height; ``min_outward`` is the least cosine between the suction
    axis and the horizontal direction from the base (z axis at the world origin) to the TCP.
    """
    radial = np.array([T_world_tcp[0], T_world_tcp[1], 0.0])
    norm = np.linalg.norm(radial)
    if norm < 1e-6:
        return True
    return bool(float(rotate(T_world_tcp[3:], Z_AXIS) @ radial) / norm >= min_outward)


def tcp_point_blocked(ctx: MotionContext, T_world_tcp: np.ndarray) -> bool:
    """Cheap pre-filter before IK: the TCP point of a pose (7,) lies below the table top or inside the pile."""
    x, y, z = T_world_tcp[:3]
    return bool(z < ctx.checker.surface_height(float(x), float(y)))


def preput_reachable(
    ctx: MotionContext, T_world_obj_put: np.ndarray, T_obj_tcp: np.ndarray, offset: np.ndarray
) -> bool:
    """:func:`reachable_approach` at the pre-put of a grasp (7,); yaw-independent, so it may run before a pick."""
    T_tcp_pre = pose_mul(translate_world(T_world_obj_put, offset), T_obj_tcp)
    return reachable_approach(T_tcp_pre, ctx.config.min_outward_approach)


def _line_valid(
    ctx: MotionContext, path: np.ndarray, first: int = 0, last: int | None = None, margin: float = 0.0
) -> bool:
    """Segments ``first .. last-1`` of a line path valid at ``margin`` in the checker's current state."""
    last = len(path) - 1 if last is None else last
    step = float(ctx.config.line_check_step)
    return all(
        ctx.checker.first_invalid_on_segment(path[i], path[i + 1], step, margin=margin) is None
        for i in range(first, last)
    )


def plan_pick(
    ctx: MotionContext, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, q_seed: np.ndarray, free_yaw: bool = False
) -> PickPlan | None:
    """Pre-grasp IK, approach and lift for a grasp (7,) on an object at T_world_obj (7,) (cached per context).

    With ``free_yaw`` only the grasp's suction axis counts; the returned plan's ``T_obj_tcp`` holds the yaw the
    IK chose.
    """
    key = np.concatenate([T_world_obj, T_obj_tcp, [float(free_yaw)]]).tobytes()
    if key not in ctx.pick_cache:
        ctx.pick_cache[key] = plan_pick_uncached(ctx, T_world_obj, T_obj_tcp, q_seed, free_yaw)
    return ctx.pick_cache[key]


def _pregrasp_ik(
    ctx: MotionContext, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, q_seed: np.ndarray, free_yaw: bool
) -> tuple[np.ndarray, IKResult] | None:
    """A pick's first stage: (T_grasp, converged collision-free IK at the pre-grasp), or None.

    None if the approach points too far inward, the pre-grasp TCP point is inside an obstacle, or no IK restart finds
    a valid configuration (the object at ``T_world_obj``, nothing held).
    """
    c = ctx.config
    T_grasp = pose_mul(T_world_obj, T_obj_tcp)
    ctx.last_failure = "pick_ik"
    if not reachable_approach(T_grasp, c.min_outward_approach):
        return None
    T_pre = translate_local(T_grasp, np.array([0.0, 0.0, -c.pregrasp_distance]))
    if tcp_point_blocked(ctx, T_pre):
        return None
    set_checker_state(ctx, T_world_obj, None)
    r = ctx.ik.solve(
        T_pre, q_init=q_seed, rng=ctx.rng, free_yaw=free_yaw, max_restarts=c.ik_restarts, accept=ctx.checker.is_valid
    )
    return (T_grasp, r) if r.converged else None


@contextlib.contextmanager
def _pick_checks(ctx: MotionContext):
    """The checker's state for a pick's checks: the pile left out with ``pick_checks = "static"``."""
    if ctx.config.pick_checks not in PICK_CHECKS:
        raise ValueError(f"unknown pick_checks {ctx.config.pick_checks!r}; known: {', '.join(PICK_CHECKS)}")
    ctx.checker.ignore_pile(ctx.config.pick_checks == "static")
    try:
        yield
    finally:
        ctx.checker.ignore_pile(False)


def plan_pick_uncached(
    ctx: MotionContext, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, q_seed: np.ndarray, free_yaw: bool
) -> PickPlan | None:
    """Uncached :func:`plan_pick`."""
    with _pick_checks(ctx):
        return _plan_pick_checked(ctx, T_world_obj, T_obj_tcp, q_seed, free_yaw)


def _plan_pick_checked(
    ctx: MotionContext, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, q_seed: np.ndarray, free_yaw: bool
) -> PickPlan | None:
    """:func:`plan_pick_uncached` in the checker's current state."""
    c = ctx.config
    found = _pregrasp_ik(ctx, T_world_obj, T_obj_tcp, q_seed, free_yaw)
    if found is None:
        return None
    T_grasp, r = found
    if free_yaw:  # the grasp with the yaw the IK chose (same point and suction axis)
        T_grasp = np.concatenate([T_grasp[:3], ctx.ik.fk(r.q)[3:]])
        T_obj_tcp = pose_mul(pose_inv(T_world_obj), T_grasp)
    T_pressed = translate_local(T_grasp, np.array([0.0, 0.0, c.press]))
    ctx.last_failure = "pick_approach"
    approach = straight_line(ctx, r.q, T_pressed)
    if approach is None:
        return None
    n_free = int(np.floor((c.pregrasp_distance - c.contact_free) / c.cartesian_step))
    if not _line_valid(ctx, approach, 0, n_free, margin=-float(c.pick_penetration)):
        return None
    with ctx.checker.spare_gripper():
        if not _line_valid(ctx, approach, n_free, margin=-float(c.pick_penetration)):
            return None
    q_grasp = approach[-1]
    T_tcp_obj = pose_mul(pose_inv(ctx.ik.fk(q_grasp)), T_world_obj)
    ctx.last_failure = "pick_lift"
    lift = straight_line(ctx, q_grasp, translate_world(ctx.ik.fk(q_grasp), np.array([0.0, 0.0, c.lift_height])))
    if lift is None:
        return None
    set_checker_state(ctx, None, None)
    ok = _line_valid(ctx, lift, 1)  # the first step leaves the contact (the cup may touch the height field)
    if ok:
        set_checker_state(ctx, None, T_tcp_obj)
        ok = _line_valid(ctx, lift, int(np.ceil(c.lift_free / c.cartesian_step)), margin=-float(c.lift_penetration))
    set_checker_state(ctx, T_world_obj, None)
    if not ok:
        return None
    return PickPlan(
        T_obj_tcp=np.asarray(T_obj_tcp, dtype=float), q_pregrasp=r.q, approach=approach, lift=lift, T_tcp_obj=T_tcp_obj
    )


def plan_put(
    ctx: MotionContext,
    T_world_obj_put: np.ndarray,
    T_obj_tcp: np.ndarray,
    offset: np.ndarray,
    q_seed: np.ndarray,
    free_yaw: bool = True,
) -> PutPlan | None:
    """Pre-put IK (object attached) and the straight insertion to the put pose.

    Args:
      ctx: Planning context (the target's hulls are removed: the object is held).
      T_world_obj_put: (7,) where the object is put.
      T_obj_tcp: (7,) grasp in the object frame; with ``free_yaw`` only its z axis counts.
      offset: (3,) world offset of the pre-put from the put pose.
      q_seed: (7,) IK seed.
      free_yaw: Let the IK choose the rotation about the suction axis.
    """
    key = np.concatenate([T_world_obj_put, T_obj_tcp, offset, [float(free_yaw)]]).tobytes()
    if key not in ctx.put_cache:
        ctx.put_cache[key] = plan_put_uncached(ctx, T_world_obj_put, T_obj_tcp, offset, q_seed, free_yaw)
    return ctx.put_cache[key]


def plan_put_uncached(
    ctx: MotionContext,
    T_world_obj_put: np.ndarray,
    T_obj_tcp: np.ndarray,
    offset: np.ndarray,
    q_seed: np.ndarray,
    free_yaw: bool,
) -> PutPlan | None:
    """Uncached :func:`plan_put`."""
    c = ctx.config
    ctx.last_failure = "place_ik"
    if not preput_reachable(ctx, T_world_obj_put, T_obj_tcp, offset):
        return None
    T_obj_pre = translate_world(T_world_obj_put, offset)
    T_tcp_pre = pose_mul(T_obj_pre, T_obj_tcp)
    set_checker_state(ctx, None, None)

    def accept(q: np.ndarray) -> bool:
        ctx.checker.attach(ctx.target_class, pose_mul(pose_inv(ctx.ik.fk(q)), T_obj_pre))
        return ctx.checker.is_valid(q)

    r = ctx.ik.solve(
        T_tcp_pre, q_init=q_seed, rng=ctx.rng, free_yaw=free_yaw, max_restarts=c.ik_restarts, accept=accept
    )
    if not r.converged:
        return None
    T_tcp_obj = pose_mul(pose_inv(ctx.ik.fk(r.q)), T_obj_pre)
    T_tcp_put = pose_mul(T_world_obj_put, pose_inv(T_tcp_obj))
    ctx.last_failure = "place_approach"
    insert = straight_line(ctx, r.q, T_tcp_put)
    if insert is None:
        return None
    set_checker_state(ctx, None, T_tcp_obj)
    ok = _line_valid(ctx, insert)
    set_checker_state(ctx, None, None)
    return PutPlan(T_tcp_obj=T_tcp_obj, q_preput=r.q, insert=insert) if ok else None


def pregrasp_axis_feasible(
    ctx: MotionContext, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, q_seed: np.ndarray
) -> bool:
    """A relaxation of :func:`plan_pick` for all yaws at once: a collision-free free-yaw pre-grasp IK exists.

    Cached per context; a grasp axis that fails it is not tried at fixed yaws (each failing fixed-yaw pick costs
    every IK restart with collision checks).
    """
    key = np.concatenate([T_world_obj, T_obj_tcp]).tobytes()
    if key not in ctx.axis_cache:
        with _pick_checks(ctx):
            ctx.axis_cache[key] = _pregrasp_ik(ctx, T_world_obj, T_obj_tcp, q_seed, free_yaw=True) is not None
    return ctx.axis_cache[key]
