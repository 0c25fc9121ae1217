"""Transport: the pick and put primitives of :mod:`plan.primitives` composed into one plan.

* **transport** = pick + transfer + put, for one of a set of grasps (object frame): the suction axis is fixed by
  the grasp normal; its yaw is chosen by a free-yaw IK at the pre-put pose (then a few alternatives), and that
  yaw fixes the pick's full TCP pose. With ``pick_first`` the roles swap: the yaw is chosen by a free-yaw IK at
  the pre-grasp and fixes the put (for puts onto the open table, where the pick in the clutter is the hard side).

A transport adds what no single primitive has: the RRT-Connect paths to the pre-grasp and, object held, from the
lift to the pre-put; the choice among a set of grasps under an attempt limit; the adaptation of the put to the grasp
actually made at execution; and, when no grasp plans, the diagnosis of the stage where each one fails. The
primitives plan one motion each and know nothing of these.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from plan.grasps import GraspSet
from plan.primitives import (
    MotionContext,
    PickPlan,
    PutPlan,
    plan_pick,
    plan_pick_uncached,
    plan_put,
    plan_put_uncached,
    pregrasp_axis_feasible,
    preput_reachable,
    set_checker_state,
    yawed,
)
from rbcore.geometry import pose_inv

_Plan = TypeVar("_Plan", PickPlan, PutPlan)

# Where a transport can fail, in the order a grasp meets them (see :func:`diagnose_transport`).
TRANSPORT_STAGES = ("pick_ik", "pick_approach", "pick_lift", "place_ik", "place_approach", "transport")


@dataclass
class TransportPlan:
    """A complete pick -> transfer -> put plan.

    Attributes:
      grasp_index: Index of the grasp used in the grasp set.
      pick: The pick.
      put: The put.
      to_pregrasp: (k, 7) RRT path from the start configuration to the pre-grasp (object not held).
      transfer: (k, 7) RRT path from the end of the lift to the pre-put (object held).
      planning_time: Wall-clock seconds spent, screening of rejected grasps included.
      length: Sum |dq| over all paths (rad), the retreat (reverse of the insert) included.
    """

    grasp_index: int
    pick: PickPlan
    put: PutPlan
    to_pregrasp: np.ndarray
    transfer: np.ndarray
    planning_time: float = 0.0

    @property
    def length(self) -> float:
        """Trajectory length sum |dq| (rad) of all segments, retreat included."""
        paths = (self.to_pregrasp, self.pick.approach, self.pick.lift, self.transfer, self.put.insert, self.put.insert)
        return float(sum(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in paths))


def _yaw_variants(
    ctx: MotionContext, plan_at: Callable[[np.ndarray, bool], _Plan | None], T_obj_tcp: np.ndarray, grasp_of
) -> Iterator[_Plan]:
    """Plans for one grasp axis, lazily: ``plan_at(T_obj_tcp, free_yaw=True)``, then, if it planned, fixed yaws
    (``extra_yaws``) turned from the grasp it chose (``grasp_of(plan)``, object frame)."""
    first = plan_at(T_obj_tcp, True)
    if first is None:  # nothing for any yaw about the axis; fixed yaws are harder still
        return
    yield first
    base = grasp_of(first)
    for angle in ctx.config.extra_yaws:
        p = plan_at(yawed(base, float(angle)), False)
        if p is not None:
            yield p


def _put_variants(
    ctx: MotionContext, T_world_obj_put: np.ndarray, T_obj_tcp: np.ndarray, offset: np.ndarray, q_seed: np.ndarray
):
    """Put plans for one grasp axis: the free-yaw solution, then fixed yaws turned from it (lazily)."""
    return _yaw_variants(
        ctx,
        lambda T, free: plan_put(ctx, T_world_obj_put, T, offset, q_seed, free_yaw=free),
        T_obj_tcp,
        lambda put: pose_inv(put.T_tcp_obj),
    )


def screen_transport(
    ctx: MotionContext,
    T_world_obj_from: np.ndarray,
    T_world_obj_to: np.ndarray,
    T_obj_tcp: np.ndarray,
    offset: np.ndarray,
    q_seed: np.ndarray,
    pick_first: bool = False,
):
    """(pick, put) pairs for one grasp whose waypoints and straight lines are all feasible (no RRT), lazily.

    The yaw about the suction axis is chosen at the put (default) or, with ``pick_first``, at the pick.
    """
    if pick_first:
        # The suction axis at the pre-put does not depend on the yaw the pick will choose: test it before any IK.
        if not preput_reachable(ctx, T_world_obj_to, T_obj_tcp, offset):
            return
        for k, pick in enumerate(_pick_variants(ctx, T_world_obj_from, T_obj_tcp, q_seed)):
            # Relaxation (cached), once the pick is known to work: without a collision-free pre-put for some yaw
            # about the axis, no fixed yaw will have one.
            if k == 0 and plan_put(ctx, T_world_obj_to, T_obj_tcp, offset, q_seed, free_yaw=True) is None:
                return
            # Seeded at the end of the lift: a pre-put near it makes a short transfer.
            put = plan_put(ctx, T_world_obj_to, pick.T_obj_tcp, offset, pick.lift[-1], free_yaw=False)
            if put is not None:
                yield pick, put
        return
    if not pregrasp_axis_feasible(ctx, T_world_obj_from, T_obj_tcp, q_seed):
        return
    for put in _put_variants(ctx, T_world_obj_to, T_obj_tcp, offset, q_seed):
        pick = plan_pick(ctx, T_world_obj_from, pose_inv(put.T_tcp_obj), q_seed)
        if pick is not None:
            yield pick, put


def _pick_variants(ctx: MotionContext, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, q_seed: np.ndarray):
    """Pick plans for one grasp axis: the free-yaw solution, then fixed yaws turned from it (lazily)."""
    return _yaw_variants(
        ctx,
        lambda T, free: plan_pick(ctx, T_world_obj, T, q_seed, free_yaw=free),
        T_obj_tcp,
        lambda pick: pick.T_obj_tcp,
    )


def plan_transport(
    ctx: MotionContext,
    T_world_obj_from: np.ndarray,
    T_world_obj_to: np.ndarray,
    grasps: GraspSet,
    offset: np.ndarray,
    q_start: np.ndarray,
    order: Sequence[int] | None = None,
    q_seed: np.ndarray | None = None,
    pick_first: bool = False,
) -> TransportPlan | None:
    """Pick the object at one pose and put it at another, with the first grasp (in ``order``) that fully plans.

    Args:
      ctx: Planning context; the checker's target hulls are moved to ``T_world_obj_from``.
      T_world_obj_from: (7,) current object pose.
      T_world_obj_to: (7,) put pose.
      grasps: Candidate grasps (object frame).
      offset: (3,) world offset of the pre-put from the put pose.
      q_start: (7,) current arm configuration (start of the RRT to the pre-grasp).
      order: Grasp indices to try (default: all, in order).
      q_seed: IK seed (default ``q_start``).
      pick_first: Choose the yaw about the suction axis at the pick rather than at the put.

    Returns:
      The plan, or None if no grasp gave one within ``max_transport_candidates`` RRT attempts.
    """
    t0 = time.perf_counter()
    seed = np.asarray(q_start if q_seed is None else q_seed, dtype=float)
    attempts = 0
    for gi in range(len(grasps)) if order is None else order:
        for pick, put in screen_transport(
            ctx, T_world_obj_from, T_world_obj_to, grasps.T_obj_tcp[gi], offset, seed, pick_first
        ):
            attempts += 1
            set_checker_state(ctx, T_world_obj_from, None)
            reach = ctx.rrt(q_start, pick.q_pregrasp)
            if reach.success:
                set_checker_state(ctx, None, pick.T_tcp_obj)
                carry = ctx.rrt(pick.lift[-1], put.q_preput)
                set_checker_state(ctx, T_world_obj_from, None)
                if carry.success:
                    assert reach.path is not None and carry.path is not None
                    return TransportPlan(gi, pick, put, reach.path, carry.path, time.perf_counter() - t0)
            if attempts >= ctx.config.max_transport_candidates:
                return None
            break  # another yaw of the same grasp rarely fixes an RRT failure; try the next grasp
    set_checker_state(ctx, T_world_obj_from, None)
    return None


def replan_put(
    ctx: MotionContext, plan: TransportPlan, T_tcp_obj: np.ndarray, T_world_obj_to: np.ndarray, offset: np.ndarray
) -> tuple[np.ndarray, PutPlan] | None:
    """Adapts the transfer and put of a plan to the grasp actually made (T_tcp_obj (7,) measured after suction).

    Returns:
      (transfer path, put plan) for the measured grasp, or None if neither the adapted nor a new path works.
    """
    T_obj_tcp = pose_inv(T_tcp_obj)
    put = plan_put_uncached(ctx, T_world_obj_to, T_obj_tcp, offset, plan.put.q_preput, free_yaw=False)
    if put is None:
        return None
    set_checker_state(ctx, None, T_tcp_obj)
    transfer = plan.transfer.copy()
    transfer[0] = plan.pick.lift[-1]
    transfer = np.vstack([transfer, put.q_preput[None]])
    if ctx.checker.path_valid(transfer, 0.01, margin=0.0) is not None:
        r = ctx.rrt(plan.pick.lift[-1], put.q_preput)
        if not r.success or r.path is None:
            set_checker_state(ctx, None, None)
            return None
        transfer = r.path
    set_checker_state(ctx, None, None)
    return transfer, put


def diagnose_transport(
    ctx: MotionContext,
    T_world_obj_from: np.ndarray,
    T_world_obj_to: np.ndarray,
    grasps: GraspSet,
    offset: np.ndarray,
    q_seed: np.ndarray,
    rng: np.random.Generator,
) -> tuple[str, ...]:
    """Why each grasp's transport fails: the first stage of :data:`TRANSPORT_STAGES` it does not pass.

    Each grasp's pick and put are planned on their own, each with a free yaw about the suction axis (relaxations of
    the coupled plan); the stage is the first failing one in the order a grasp meets them, pick before put. A grasp
    whose pick and put both plan gets ``transport``: the coupled plan (one yaw for both), its RRT queries or the
    attempt limit of :func:`plan_transport` failed it. Plans are not cached and IK restarts draw from ``rng``, not
    the context's generator, so the diagnosis does not change what later plans find. For a transport that
    :func:`plan_transport` could not plan, the furthest stage over the grasps (:func:`furthest_stage`) says where it
    failed.
    """
    stages = []
    saved, ctx.rng = ctx.rng, rng
    try:
        for gi in range(len(grasps)):
            T_obj_tcp = grasps.T_obj_tcp[gi]
            if (
                plan_pick_uncached(ctx, T_world_obj_from, T_obj_tcp, q_seed, free_yaw=True) is None
                or plan_put_uncached(ctx, T_world_obj_to, T_obj_tcp, offset, q_seed, free_yaw=True) is None
            ):
                stages.append(ctx.last_failure)
            else:
                stages.append("transport")
    finally:
        ctx.rng = saved
        set_checker_state(ctx, T_world_obj_from, None)
    return tuple(stages)


def furthest_stage(stages: Sequence[str]) -> str:
    """The latest of :data:`TRANSPORT_STAGES` among ``stages`` (``pick_ik`` for none)."""
    return max(stages, key=TRANSPORT_STAGES.index, default="pick_ik")
