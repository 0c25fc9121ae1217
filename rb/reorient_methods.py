"""Reorientation methods: how the pipeline chooses and plans the pose an object is put down in before a regrasp.

A method is chosen once, by name (:data:`METHODS`, :func:`method`), and handed to :func:`rb.pipeline.run_task`
as a typed value. Each one gets a :class:`ReorientJob` (what the robot knows when direct pick-and-place failed)
and returns a :class:`ReorientChoice` (the planned transport to the reorientation pose and the goal grasps to
regrasp with, in order) or None.

* ``heuristic``: the original work's baseline. One goal grasp, the visible point nearest the visible points' centroid;
  the class's canonical upright orientation at one fixed spot, turned to ``n_yaws`` yaws, keeping those whose
  goal-grasp normal is within ``max_angle_deg`` of -x (towards the robot base), in increasing yaw; ``pick_grasps``
  grasps drawn at random from ``pick_pool`` visible ones per pose; no test that the regrasp will be possible;
  after the object settles, the place is planned with ``place_grasps`` random goal grasps.
* ``heuristic_screen``: this project's stronger variant: up to ``reorient_goal_grasps`` goal grasps that can be
  placed at all; free spots of the reorientation area nearest a preferred one; a pose is accepted only when the
  regrasp with that goal grasp passes its screen (IK and straight lines, no RRT) at the predicted settled pose;
  pick grasps with upward normals first; the regrasp tries the chosen goal grasp first.
* ``reorientbot``: the learned selection (:mod:`rb.selection`): the pile grasps that can be picked are found
  exactly (:func:`pickable_pile_grasps`); the scorers rank the candidates with them; the top ones are planned in
  order, each with every pickable pile grasp, those of best predicted validity first, until one plans; with
  ``screen_regrasp`` a pose is planned only when a regrasp from its predicted rest passes the pickable label's test
  (:func:`regrasp_screen`), and with ``screen_fallback`` the ``top_k`` best unscreened when none passes; the
  regrasp tries the goal grasp that passed first, then the others in the order of their predicted pickability at
  that pose. Its ablations are :data:`VARIANTS`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from ml_collections import ConfigDict

from plan import grasps as grasps_lib
from plan import primitives, reorient
from plan import transport as transport_lib
from rbcore.errors import ConfigError, unknown
from rbcore.geometry import axis_angle_to_quat, quat_mul, quat_normalize, rotate
from sim import objects as object_registry
from sim.robot import HOME_Q
from sim.task import TaskScene

Z_AXIS = np.array([0.0, 0.0, 1.0])


def default_config() -> ConfigDict:
    """Settings of every method (each method reads its own block)."""
    c = ConfigDict()
    h = ConfigDict()
    h.xy = (0.5, -0.5)  # m, where the original puts the object down
    h.n_yaws = 16
    h.max_angle_deg = 45.0  # goal-grasp normal within this of -x
    h.pick_pool = 100  # visible pick grasps sampled
    h.pick_grasps = 3  # drawn from the pool per pose
    h.place_grasps = 20  # random goal grasps for the place after the reorientation
    c.heuristic = h
    s = ConfigDict()
    s.goal_grasps = 6  # goal grasps tried for a pose
    s.positions = 2  # free positions tried per goal grasp
    s.pick_min_normal_z = -0.1  # pick grasps whose world normal points further down are not tried
    s.area = reorient.default_config()
    c.heuristic_screen = s
    from rb import selection

    c.reorientbot = selection.default_config()
    return c


@dataclass(frozen=True)
class ReorientJob:
    """What a method plans with.

    Attributes:
      ts: The task.
      heightmap: (128, 128) pile heightmap without the target (the reorientation area's free space).
      scene_heightmap: (128, 128) heightmap with the target (the learned scorers' input).
      T_world_obj: (7,) the target's pose in the pile.
      goal: Goal grasps (object frame) visible on the goal pose.
      pick_grasps: Samples ``n`` grasps (object frame; None: the pipeline's default count) on the target's visible
        surface in the pile.
      place_offset: (3,) world offset of the pre-place from the goal pose.
      q_start: (7,) the arm's configuration.
      rng: The task's generator.
      config: :func:`default_config`.
      primitives_config: The primitives' config (``reorient_clearance``, ``reorient_above``).
    """

    ts: TaskScene
    heightmap: np.ndarray
    scene_heightmap: np.ndarray
    T_world_obj: np.ndarray
    goal: grasps_lib.GraspSet
    pick_grasps: Callable[[int | None], grasps_lib.GraspSet]
    place_offset: np.ndarray
    q_start: np.ndarray
    rng: np.random.Generator
    config: ConfigDict
    primitives_config: ConfigDict


@dataclass(frozen=True)
class ReorientChoice:
    """A planned reorientation.

    Attributes:
      transport: Pick in the pile -> put at ``pose``.
      pose: (7,) the put pose (``reorient_clearance`` above the table).
      place_order: Goal-grasp indices (into ``job.goal``) to try for the regrasp, in order.
      poses_tried: Candidate poses whose transport was planned.
      selection: The learned selection the pose came from (``reorientbot`` only), for pictures.
      screened: Whether the pose passed the regrasp screen (False: planned unscreened because no pose passed;
        None: the method has no screen).
    """

    transport: transport_lib.TransportPlan
    pose: np.ndarray
    place_order: tuple[int, ...]
    poses_tried: int
    selection: Any = None
    screened: bool | None = None


@dataclass(frozen=True)
class NoReorientation:
    """Why a method has no reorientation, when it can tell more than "none planned" (None).

    Attributes:
      stage: The pipeline's failure stage (``rb.pipeline.FAILURE_STAGES``).
      reason: One line for the task's failure message.
      screened: Whether the poses it tried had passed the regrasp screen (as :attr:`ReorientChoice.screened`).
    """

    stage: str
    reason: str
    screened: bool | None = None


Method = Callable[[primitives.MotionContext, ReorientJob], "ReorientChoice | NoReorientation | None"]


def _above(job: ReorientJob) -> np.ndarray:
    return np.array([0.0, 0.0, float(job.primitives_config.reorient_above)])


def centroid_grasp(goal: grasps_lib.GraspSet) -> int:
    """Index of the goal grasp nearest the centroid of the goal grasps' points (the visible surface, sampled)."""
    if not len(goal):
        raise ConfigError("no goal grasp to choose from")
    return int(np.argmin(np.linalg.norm(goal.points - goal.points.mean(axis=0), axis=1)))


def heuristic_yaws(upright_quat: np.ndarray, normal_obj: np.ndarray, n_yaws: int, max_angle_deg: float) -> np.ndarray:
    """Orientations (k, 4): upright turned to ``n_yaws`` yaws, keeping those whose normal faces within the angle of -x.

    The angle is that of the normal's horizontal part (3, object frame normal); yaws in increasing order from -pi,
    as the original tries them. A normal that is vertical when upright faces every way alike: every yaw is kept.
    """
    yaws = np.linspace(-np.pi, np.pi, int(n_yaws), endpoint=False)
    quats = np.array([quat_normalize(quat_mul(axis_angle_to_quat(Z_AXIS, y), upright_quat)) for y in yaws])
    n = rotate(quats, np.broadcast_to(np.asarray(normal_obj, dtype=float), (len(quats), 3)))[:, :2]
    norm = np.linalg.norm(n, axis=1)
    if np.all(norm < 1e-6):
        return quats
    angle = np.arccos(np.clip(-n[:, 0] / np.maximum(norm, 1e-12), -1.0, 1.0))
    return quats[angle <= np.deg2rad(max_angle_deg) + 1e-9]


def plan_heuristic(ctx: primitives.MotionContext, job: ReorientJob) -> ReorientChoice | None:
    """The original work's heuristic (see the module docstring)."""
    h = job.config.heuristic
    obj = object_registry.load(job.ts.target_class)
    pts = obj.points()
    gi = centroid_grasp(job.goal)
    pool = job.pick_grasps(int(h.pick_pool))
    if not len(pool):
        return None
    above = _above(job)
    yaws = heuristic_yaws(np.asarray(obj.upright_quat), job.goal.normals[gi], h.n_yaws, h.max_angle_deg)
    for tried, quat in enumerate(yaws, start=1):
        R = reorient.pose_on_table(quat, np.asarray(h.xy), pts, job.primitives_config.reorient_clearance)
        order = [int(i) for i in job.rng.choice(len(pool), size=min(int(h.pick_grasps), len(pool)), replace=False)]
        plan = transport_lib.plan_transport(
            ctx, job.T_world_obj, R, pool, above, job.q_start, order=order, q_seed=HOME_Q, pick_first=True
        )
        if plan is not None:
            place = job.rng.permutation(len(job.goal))[: int(h.place_grasps)]
            return ReorientChoice(plan, R, tuple(int(i) for i in place), tried)
    return None


def pick_grasp_order(T_world_obj: np.ndarray, grasps: grasps_lib.GraspSet, min_normal_z: float) -> list[int]:
    """Grasp indices by descending world-z of the surface normal, those below ``min_normal_z`` left out.

    Approaching from above keeps the wrist out of the clutter around the object, so those grasps are tried first.
    """
    nz = rotate(np.broadcast_to(T_world_obj[3:], (len(grasps), 4)), grasps.normals)[:, 2]
    return [int(i) for i in np.argsort(-nz, kind="stable") if nz[i] >= min_normal_z]


def plan_heuristic_screen(ctx: primitives.MotionContext, job: ReorientJob) -> ReorientChoice | None:
    """This project's screened heuristic (see the module docstring)."""
    s = job.config.heuristic_screen
    ts, goal = job.ts, job.goal
    obj = object_registry.load(ts.target_class)
    pts = obj.points()
    picks = job.pick_grasps(None)
    if not len(picks):
        return None
    positions = reorient.free_positions(job.heightmap, obj.longest_extent, s.area)[: int(s.positions)]
    above = _above(job)
    pick_order = pick_grasp_order(job.T_world_obj, picks, s.pick_min_normal_z)
    # Only goal grasps that can be placed at all are worth a reorientation (the put side is cached); lazily.
    placeable = (
        gi
        for gi in range(len(goal))
        if primitives.plan_put(ctx, ts.goal.goal_pose, goal.T_obj_tcp[gi], job.place_offset, HOME_Q) is not None
    )
    tried = 0
    for gi in itertools.islice(placeable, int(s.goal_grasps)):
        quat = reorient.heuristic_orientation(obj.upright_quat, goal.normals[gi])
        for xy in positions:
            R = reorient.pose_on_table(quat, xy, pts, job.primitives_config.reorient_clearance)
            R_rest = reorient.pose_on_table(quat, xy, pts, 0.0)
            feasible = transport_lib.screen_transport(
                ctx, R_rest, ts.goal.goal_pose, goal.T_obj_tcp[gi], job.place_offset, HOME_Q
            )
            if next(feasible, None) is None:
                continue
            tried += 1
            plan = transport_lib.plan_transport(
                ctx, job.T_world_obj, R, picks, above, job.q_start, order=pick_order, q_seed=HOME_Q, pick_first=True
            )
            if plan is not None:
                order = (gi, *(i for i in range(len(goal)) if i != gi))
                return ReorientChoice(plan, R, order, tried)
    return None


def pickable_pile_grasps(
    ctx: primitives.MotionContext, T_world_obj: np.ndarray, picks: grasps_lib.GraspSet
) -> list[int]:
    """Indices of the pile grasps whose pick (pre-grasp IK, approach, lift; any yaw) plans in the pile.

    This does not depend on where the object will be put, so it is checked exactly, once per task; the plans are
    cached in the context, and the transports reuse them.
    """
    return [
        i
        for i in range(len(picks))
        if primitives.plan_pick(ctx, T_world_obj, picks.T_obj_tcp[i], HOME_Q, free_yaw=True) is not None
    ]


def plan_reorientbot(ctx: primitives.MotionContext, job: ReorientJob) -> ReorientChoice | NoReorientation | None:
    """The learned selection (see the module docstring and :mod:`rb.selection`).

    Searched with the context's IK effort first; where that finds no pickable pile grasp, or no pose that passes the
    regrasp screen and plans, the search is repeated with ``retry_restarts`` IK restarts (the plans found carried
    over), so that the harder search costs time only on the tasks that need it.
    """
    picks = job.pick_grasps(None)
    selections: dict[tuple[int, ...], Any] = {}  # by the pickable pile grasps: scored once
    c = job.config.reorientbot
    choice = _search_reorientbot(ctx, job, picks, selections, int(c.screen_pool_max))
    more = int(c.retry_restarts)
    if more > int(ctx.config.ik_restarts) and _choice_rank(choice) < 2:
        retry = _search_reorientbot(ctx.with_restarts(more), job, picks, selections, int(c.retry_screen_pool))
        if _choice_rank(retry) > _choice_rank(choice):
            choice = retry
    return choice


def _choice_rank(choice: ReorientChoice | NoReorientation | None) -> int:
    """2: a planned pose the screen passed (or no screen), 1: one planned unscreened, 0: none."""
    if not isinstance(choice, ReorientChoice):
        return 0
    return 1 if choice.screened is False else 2


def _search_reorientbot(
    ctx: primitives.MotionContext,
    job: ReorientJob,
    picks: grasps_lib.GraspSet,
    selections: dict[tuple[int, ...], Any],
    screen_limit: int,
) -> ReorientChoice | NoReorientation | None:
    """One search of :func:`plan_reorientbot` with the context's IK effort, screening at most ``screen_limit``
    poses; ``selections`` keeps the scorers' selections by the pickable pile grasps they were made with."""

    usable = pickable_pile_grasps(ctx, job.T_world_obj, picks)
    if not usable:
        return NoReorientation(
            "reorient_pick", f"none of the {len(picks)} grasps on the target in the pile can be picked"
        )
    if tuple(usable) not in selections:
        selections[tuple(usable)] = _select(job, picks, usable)
    sel = selections[tuple(usable)]
    if sel is None:
        return None
    return _plan_selection(ctx, job, picks, usable, sel, screen_limit)


def _select(job: ReorientJob, picks: grasps_lib.GraspSet, usable: list[int]) -> Any:
    from rb import selection

    return selection.select(
        job.ts.gripper,
        job.ts.target_class,
        job.scene_heightmap,
        job.heightmap,
        job.T_world_obj,
        job.goal,
        picks,
        job.rng,
        job.config.reorientbot,
        pickable_picks=usable,
    )


def _plan_selection(
    ctx: primitives.MotionContext,
    job: ReorientJob,
    picks: grasps_lib.GraspSet,
    usable: list[int],
    sel: Any,
    screen_limit: int,
) -> ReorientChoice | NoReorientation:
    """Screens (at most ``screen_limit`` of) and plans a selection's poses in order (see the module docstring)."""
    from rb import selection

    above = _above(job)
    c = job.config.reorientbot
    first: list[int | None] = [None] * len(sel.poses)  # per pose, the goal grasp that passed the screen
    screened: bool | None = None
    if c.screen_regrasp:
        passed: dict[int, int] = {}  # row -> the goal grasp that passed
        block = int(c.screen_pool)
        for k, R in enumerate(sel.poses[:screen_limit]):
            if k >= block and k % block == 0 and passed:
                break  # beyond the first block only while none has passed
            fit = regrasp_screen(ctx, job, R, [int(i) for i in sel.goal_order[k][: int(c.screen_goal_grasps)]])
            if fit is not None:
                passed[k] = fit
                if len(passed) == int(c.top_k):
                    break
        if not passed and not c.screen_fallback:
            n = min(len(sel.poses), screen_limit)
            why = f"none of the {n} best poses passed the regrasp screen from its rest"
            return NoReorientation("reorient_plan", why)
        # None passed: the top_k by validity (the pool's first rows), unscreened, as without the screen.
        candidates = list(passed) if passed else list(range(min(int(c.top_k), len(sel.poses))))
        rows = selection.trying_order(sel, candidates, bool(c.use_length))
        sel = sel.take(rows)
        first = [passed.get(r) for r in rows]
        screened = bool(passed)
    for k, R in enumerate(sel.poses):
        goal_order = [int(i) for i in sel.goal_order[k]]
        fit = first[k]
        if fit is not None:
            goal_order = [fit, *(i for i in goal_order if i != fit)]
        # Every pickable pile grasp, those the model rates best for this pose first.
        scored = [int(i) for i in sel.pick_order[k]]
        seen = set(scored)
        order = scored + [i for i in usable if i not in seen]
        plan = transport_lib.plan_transport(
            ctx, job.T_world_obj, R, picks, above, job.q_start, order=order, q_seed=HOME_Q, pick_first=True
        )
        if plan is not None:
            rated = set(goal_order)
            rest = [i for i in range(len(job.goal)) if i not in rated]
            return ReorientChoice(plan, R, (*goal_order, *rest), k + 1, sel, screened)
    how = {True: " that passed the regrasp screen", False: " planned unscreened (none passed the screen)", None: ""}
    return NoReorientation(
        "reorient_plan", f"none of the {len(sel.poses)} poses{how[screened]} could be reached and put down", screened
    )


def regrasp_screen(
    ctx: primitives.MotionContext, job: ReorientJob, pose: np.ndarray, goal_grasps: Sequence[int]
) -> int | None:
    """The first of ``goal_grasps`` (indices into ``job.goal``) that can regrasp the object from where a release at
    ``pose`` comes to rest in the labels' drop world (:func:`sim.drops.settle_c`) and put it at the goal, by the
    pickable label's regrasp test (:func:`plan.labels.regrasp_label`); None if none can, or the drop leaves the
    table or does not settle."""
    from plan import labels
    from sim import drops

    drop = drops.settle_c(job.ts.target_class, np.asarray(pose, dtype=float)[None])
    if not drop.settled[0] or drop.left_table[0]:
        return None
    rest = drop.poses[0]
    for gi in goal_grasps:
        if labels.regrasp_label(ctx, rest, job.goal.T_obj_tcp[gi], job.ts.goal.goal_pose, job.place_offset, HOME_Q):
            return int(gi)
    return None


BASE_METHODS: dict[str, Method] = {
    "heuristic": plan_heuristic,
    "heuristic_screen": plan_heuristic_screen,
    "reorientbot": plan_reorientbot,
}

# Ablations of the learned method: a base method with overrides of its config block (rb eval reports each as a row).
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "reorientbot_k1": ("reorientbot", {"top_k": 1}),
    "reorientbot_k96": ("reorientbot", {"top_k": 96}),
    "reorientbot_no_length": ("reorientbot", {"use_length": False}),
    "reorientbot_no_pickable": ("reorientbot", {"use_pickable": False}),
    "reorientbot_no_screen": ("reorientbot", {"screen_regrasp": False}),
    "reorientbot_no_fallback": ("reorientbot", {"screen_fallback": False}),
    "reorientbot_wide_screen": ("reorientbot", {"screen_pool_max": 480}),
    "reorientbot_validity_rank": ("reorientbot", {"rank": "validity"}),  # the paper's rule alone
    "reorientbot_joint": ("reorientbot", {"rank": "joint"}),
    # Beyond the paper: where the regrasp after the reorientation does not plan, reorient once more from the rest.
    "reorientbot_twice": ("reorientbot", {"max_reorientations": 2}),
}


def _variant(name: str) -> Method:
    base, overrides = VARIANTS[name]

    def run(ctx: primitives.MotionContext, job: ReorientJob) -> ReorientChoice | NoReorientation | None:
        config = ConfigDict(job.config.to_dict())
        config[base].update(overrides)
        return BASE_METHODS[base](ctx, replace(job, config=config))

    run.__name__ = run.__qualname__ = f"plan_{name}"
    run.__doc__ = f"{base} with {overrides}."
    return run


METHODS: dict[str, Method] = {**BASE_METHODS, **{name: _variant(name) for name in VARIANTS}}


def method(name: str) -> Method:
    """The method of a name; raises ConfigError listing :data:`METHODS` for an unknown one."""
    if name not in METHODS:
        raise ConfigError(unknown("reorientation method", name, METHODS))
    return METHODS[name]


def base_method(name: str) -> str:
    """The method a name runs: a variant's base, else the name itself."""
    return VARIANTS[name][0] if name in VARIANTS else name


def variant_bases() -> dict[str, str]:
    """Variant name -> base method name, for the reports' ablation tables."""
    return {name: base for name, (base, _) in VARIANTS.items()}


def max_reorientations(name: str, methods_config: ConfigDict) -> int:
    """Reorientations a method may execute in one task: its block's ``max_reorientations``, else 1 (the paper's)."""
    return int(method_settings(name, methods_config.to_dict()).get("max_reorientations", 1))


def method_settings(name: str, methods_config: dict[str, Any]) -> dict[str, Any]:
    """The config block a method runs with (a variant's base block with its overrides), as a plain dict.

    Args:
      name: Method name (:data:`METHODS`).
      methods_config: The methods' config (:func:`default_config`) as a dict.
    """
    method(name)
    base, overrides = VARIANTS.get(name, (name, {}))
    block = dict(methods_config[base])
    unknown_keys = sorted(set(overrides) - set(block))
    if unknown_keys:
        raise ConfigError(f"variant {name} overrides unknown {base} settings {unknown_keys}")
    return {**block, **overrides}
