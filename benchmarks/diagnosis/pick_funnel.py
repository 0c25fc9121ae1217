"""The pick's checks one at a time (:func:`plan.primitives.plan_pick_uncached` with free yaw, piecewise, with the
primitives' own functions), and where a grasp lies relative to the arm."""

from __future__ import annotations

import numpy as np

from diagnosis.contacts import classify, dominant, first_invalid

SHOULDER = np.array([0.0, 0.0, 0.333])  # joint 2 axis of the Panda (base at the origin)


def pick_funnel(
    ctx,
    T_world_obj: np.ndarray,
    T_obj_tcp: np.ndarray,
    q_seed: np.ndarray,
    pile_classes: list[str],
    ignore_pile_final: bool = False,
    ignore_pile_approach: bool = False,
) -> dict:
    """:func:`plan.primitives.plan_pick_uncached` (free yaw) check by check, with the primitives' own functions;
    returns the first failing stage and its details. ``ignore_pile_*``: the pile left out of the approach's end / all
    of it."""
    from plan import primitives as P
    from rbcore.geometry import pose_inv, pose_mul

    c = ctx.config
    out: dict = {}
    static = c.pick_checks == "static"
    with P._pick_checks(ctx):
        T_grasp = pose_mul(T_world_obj, T_obj_tcp)
        if not P.reachable_approach(T_grasp, c.min_outward_approach):
            return {"stage": "axis_toward_base"}
        T_pre = P.translate_local(T_grasp, np.array([0.0, 0.0, -c.pregrasp_distance]))
        if P.tcp_point_blocked(ctx, T_pre):
            return {"stage": "pregrasp_below_surface"}
        P.set_checker_state(ctx, T_world_obj, None)
        rejected: list[dict] = []

        def accept(q: np.ndarray) -> bool:
            ok = ctx.checker.is_valid(q)
            if not ok:
                rejected.append(classify(ctx.checker.check(q), pile_classes))
            return ok

        r = ctx.ik.solve(T_pre, q_init=q_seed, rng=ctx.rng, free_yaw=True, max_restarts=c.ik_restarts, accept=accept)
        out["ik_rejected"] = len(rejected)
        if not r.converged:
            if not rejected:
                return {**out, "stage": "pregrasp_ik_no_solution", "pos_err": r.pos_error, "rot_err": r.rot_error}
            return {
                **out,
                "stage": f"pregrasp_collision/{dominant(rejected)}",
                "hits": rejected,
            }
        T_grasp = np.concatenate([T_grasp[:3], ctx.ik.fk(r.q)[3:]])
        T_pressed = P.translate_local(T_grasp, np.array([0.0, 0.0, c.press]))
        approach = P.straight_line(ctx, r.q, T_pressed)
        if approach is None:
            return {**out, "stage": "approach_ik"}
        n_free = int(np.floor((c.pregrasp_distance - c.contact_free) / c.cartesian_step))
        margin = -float(c.pick_penetration)
        if ignore_pile_approach:
            ctx.checker.ignore_pile(True)
        if not P._line_valid(ctx, approach, 0, n_free, margin=margin):
            hit = first_invalid(ctx, approach, 0, n_free, margin, pile_classes)
            return {**out, "stage": f"approach_collision/{dominant([hit])}", "hits": [hit]}
        P.set_checker_state(ctx, None, None)
        if ignore_pile_final:
            ctx.checker.ignore_pile(True)
        if not P._line_valid(ctx, approach, n_free, margin=margin):
            hit = first_invalid(ctx, approach, n_free, len(approach) - 1, margin, pile_classes)
            return {**out, "stage": f"approach_final_collision/{dominant([hit])}", "hits": [hit]}
        ctx.checker.ignore_pile(static)
        q_grasp = approach[-1]
        T_tcp_obj = pose_mul(pose_inv(ctx.ik.fk(q_grasp)), T_world_obj)
        lift = P.straight_line(ctx, q_grasp, P.translate_world(ctx.ik.fk(q_grasp), np.array([0.0, 0.0, c.lift_height])))
        if lift is None:
            return {**out, "stage": "lift_ik"}
        P.set_checker_state(ctx, None, None)
        if not P._line_valid(ctx, lift, 1):
            hit = first_invalid(ctx, lift, 1, len(lift) - 1, 0.0, pile_classes)
            P.set_checker_state(ctx, T_world_obj, None)
            return {**out, "stage": f"lift_robot_collision/{dominant([hit])}", "hits": [hit]}
        P.set_checker_state(ctx, None, T_tcp_obj)
        first = int(np.ceil(c.lift_free / c.cartesian_step))
        lm = -float(c.lift_penetration)
        if not P._line_valid(ctx, lift, first, margin=lm):
            hit = first_invalid(ctx, lift, first, len(lift) - 1, lm, pile_classes)
            P.set_checker_state(ctx, T_world_obj, None)
            return {**out, "stage": f"lift_object_collision/{dominant([hit])}", "hits": [hit]}
        P.set_checker_state(ctx, T_world_obj, None)
        return {**out, "stage": "ok"}


def geometry(T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, pregrasp: float, min_outward: float) -> dict:
    """Where a grasp is: TCP and pre-grasp distances from the base / shoulder, normal tilt, outward cosine."""
    from plan import primitives as P
    from rbcore.geometry import pose_mul, rotate

    T = pose_mul(T_world_obj, T_obj_tcp)
    pre = P.translate_local(T, np.array([0.0, 0.0, -pregrasp]))
    axis = rotate(T[3:], np.array([0.0, 0.0, 1.0]))  # suction axis = -normal
    normal = -axis
    radial = np.array([T[0], T[1], 0.0])
    rn = np.linalg.norm(radial)
    return {
        "grasp_xyz": np.round(T[:3], 3).tolist(),
        "pregrasp_r_base_xy": round(float(np.linalg.norm(pre[:2])), 3),
        "pregrasp_d_shoulder": round(float(np.linalg.norm(pre[:3] - SHOULDER)), 3),
        "normal_tilt_deg": round(float(np.degrees(np.arccos(np.clip(normal[2], -1, 1)))), 1),
        "outward_cos": round(float(axis @ radial / rn), 3) if rn > 1e-6 else None,
        "axis_limit_cos": min_outward,
    }
