"""Why no pile grasp of a ``reorient_pick`` failure can be picked: each grasp's first failing check, and what
would change it.

For the first ``--n`` records of an ``rb eval`` folder whose learned method failed at ``reorient_pick``, the task is
rebuilt as :mod:`benchmarks.rest_fidelity` does and run again through :func:`rb.pipeline.run_task` (same method, run
seed and pipeline config as the evaluation, ``try_direct=False``) up to
:func:`rb.reorient_methods.pickable_pile_grasps`, which is intercepted: the real function runs first on the
pipeline's own context and pile grasps (this must find none again: ``reproduced``), then each grasp is put through
:func:`plan.primitives.plan_pick_uncached`'s checks one at a time (the primitives' own functions, called piecewise,
in the same order, with the same configuration):

1. ``axis_toward_base``: :func:`primitives.reachable_approach` rejects the suction axis;
2. ``pregrasp_below_surface``: :func:`primitives.tcp_point_blocked`;
3. ``pregrasp_ik_no_solution``: the free-yaw pre-grasp IK (``ik_restarts`` restarts, seeded at HOME_Q) converged
   in no attempt (``unreachable`` when 32 more restarts without any collision test do not converge either);
4. ``pregrasp_collision/<what>``: it converged, but every converged solution collided at the checker's margin;
   ``<what>`` is the most frequent thing hit over the rejected solutions (``pile``, ``target``, ``table``, ``shelf``,
   ``row``, ``self``);
5. ``approach_ik``: the straight approach has no IK chain (an IK step failed or jumped);
6. ``approach_collision/<what>``: its first part (target present) collides at margin ``-pick_penetration``;
7. ``approach_final_collision/<what>``: its last ``contact_free`` m (target left out) collides;
8. ``lift_ik``, ``lift_robot_collision/<what>``, ``lift_object_collision/<what>`` (the held object, with
   ``lift_penetration`` tolerated): the lift;
9. ``ok``.

The piecewise funnel is checked against the real ``plan_pick_uncached`` on the same random stream
(``replica_agreement``).
Sensitivity (a task counts when >= 1 of its grasps passes): ``a_final_ignore_pile`` (pile left out on the last
``contact_free`` m of the approach), ``a_approach_ignore_pile`` (on the whole approach), ``b_margin0`` (checker margin
0 instead of :data:`plan.planning_scene.DEFAULT_MARGIN`), ``b_margin0_thin`` (also the Panda link capsules 1 cm
thinner), ``c_restarts32`` (32 IK restarts), ``no_self_collision`` (the robot's self-collision pairs left out),
``static`` (``pick_checks = "static"``: the pile left out of the pick's checks,
the original's leniency), ``abc`` (a + b + c).

Usage: ``nice -n 19 python benchmarks/pick_diagnosis.py --eval docs/eval [--grippers i_shape,l_shape] [--n 30]
[--workers 2] [--json out.json]``
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np
from diagnosis.contacts import base_contacts
from diagnosis.pick_funnel import geometry, pick_funnel
from diagnosis.variants import VARIANTS, Variant

from rbcore.process_pool import spawn_pool

# ------------------------------------------------------------------------------------------------- one task


def one(args: tuple[dict, str, dict, list[str]]) -> dict:
    """Reruns one record's task to its pile-grasp check and diagnoses every pile grasp."""
    rec, layout, config_raw, variants = args
    t0 = time.perf_counter()
    from diagnosis.records import pipeline_config

    from plan import primitives
    from rb import pipeline, reorient_methods
    from rbcore.geometry import pose_mul
    from sim import pile as pile_lib
    from sim.robot import HOME_Q

    config = pipeline_config(config_raw)

    from rest_fidelity import task_scene  # benchmarks/ is on the path of a script run from it

    ts = task_scene(rec, layout)
    seen: dict = {}
    real = reorient_methods.pickable_pile_grasps

    def spy(ctx, T_world_obj, picks):
        usable = real(ctx, T_world_obj, picks)
        seen.update(ctx=ctx, T=np.asarray(T_world_obj), picks=picks, usable=usable)
        return []  # stop the pipeline here (NoReorientation)

    reorient_methods.pickable_pile_grasps = spy
    try:
        res = pipeline.run_task(ts, method=rec["method"], seed=rec["run_seed"], config=config, try_direct=False)
    finally:
        reorient_methods.pickable_pile_grasps = real
    d0 = ts.new_data()
    base_xyz = d0.xpos[ts.world.model.body("panda/link0").id].copy()
    keep = pile_lib.default_config()
    keep.keep_box = 0.25  # the original's containment rule
    out = {
        "task": rec["task"],
        "gripper": rec["gripper"],
        "run_seed": rec["run_seed"],
        "target_class": ts.target_class,
        "rerun_stage": res.failure_stage,
    }
    if not seen:
        out["error"] = "the pipeline did not reach the pile-grasp check"
        return out
    ctx, T, picks = seen["ctx"], seen["T"], seen["picks"]
    pile_classes = [cls for cls, _ in ctx.checker.scene.pile_objects]
    c = ctx.config
    primitives.set_checker_state(ctx, T, None)
    out.update(
        base_blocked=base_contacts(ctx.checker, pile_classes),
        base_blocked_margin0=base_contacts(ctx.checker, pile_classes, 0.0),
        target_rel_base=np.round(T[:3] - base_xyz, 3).tolist(),
        target_in_original_keep_box=bool(pile_lib.in_keep_box([ts.target_class], T[None], keep)[0]),
        n_grasps=len(picks),
        reproduced=len(seen["usable"]) == 0,
        n_pickable_pipeline=len(seen["usable"]),
    )
    grasps, agree = [], 0
    stages: dict[str, list[str]] = {v: [] for v in variants}
    for gi in range(len(picks)):
        G = picks.T_obj_tcp[gi]
        g = {"i": gi, **geometry(T, G, c.pregrasp_distance, c.min_outward_approach)}
        # the real pick on a fixed stream, then the funnel on the same stream
        ctx.rng = np.random.default_rng([rec["run_seed"], gi, 99])
        ok_real = primitives.plan_pick_uncached(ctx, T, G, HOME_Q, free_yaw=True) is not None
        for v in variants:
            ctx.rng = np.random.default_rng([rec["run_seed"], gi, 99])
            with Variant(ctx, v) as flags:
                f = pick_funnel(ctx, T, G, HOME_Q, pile_classes, **flags)
            stages[v].append(f["stage"])
            if v == "base":
                g.update(f)
                agree += (f["stage"] == "ok") == ok_real
                g["ok_real"] = ok_real
        if g["stage"] == "pregrasp_ik_no_solution":
            # kinematic reach: 32 more restarts, no collision test
            ctx.rng = np.random.default_rng([rec["run_seed"], gi, 7])
            T_pre = primitives.translate_local(pose_mul(T, G), np.array([0.0, 0.0, -c.pregrasp_distance]))
            r = ctx.ik.solve(T_pre, q_init=HOME_Q, rng=ctx.rng, free_yaw=True, max_restarts=32)
            g["reachable_32_restarts_no_collision"] = bool(r.converged)
        grasps.append(g)
    out.update(
        replica_agreement=f"{agree}/{len(picks)}",
        reasons=dict(Counter(stages["base"])),
        pickable={v: sum(s == "ok" for s in stages[v]) for v in variants},
        variant_reasons={v: dict(Counter(stages[v])) for v in variants if v != "base"},
        grasps=grasps,
        wall_s=round(time.perf_counter() - t0, 1),
    )
    return out


def survey_one(args: tuple[int, int]) -> tuple[int, int, list[float], bool, bool]:
    """(pile seed, target, target position, target inside the original's keep box, a pile object (target included)
    within the checker's margin of the Panda's base capsules) of one pile."""
    from plan.collision import CollisionChecker
    from plan.planning_scene import PlanningScene
    from sim import pile as pile_lib

    seed, target = args
    p = pile_lib.simulate_pile(seed)
    keep = pile_lib.default_config()
    keep.keep_box = 0.25
    T = p.poses[target]
    ps = PlanningScene(pile_objects=tuple(zip(p.classes, p.poses, strict=True)))
    blocked = bool(base_contacts(CollisionChecker(ps), list(p.classes)))
    inside = bool(pile_lib.in_keep_box([p.classes[target]], T[None], keep)[0])
    return seed, target, np.round(T[:3], 3).tolist(), inside, blocked


def survey(records: list[dict], gripper: str, method: str, seed: int, info: dict) -> dict:
    """Failure at ``reorient_pick`` (method) and direct planning, by target inside / outside the original keep box
    and by the target's distance from the base (``info``: :func:`survey_one` by (pile seed, target))."""
    out: dict = {}
    for name, pred, keep in (
        (
            "method_reorient_pick",
            lambda r: r["failure_stage"] == "reorient_pick",
            lambda r: r["method"] == method and r["run_seed"] == seed,
        ),
        ("direct_planned", lambda r: bool(r["direct_planned"]), lambda r: r["method"] == "direct"),
    ):
        rows = [r for r in records if r["gripper"] == gripper and keep(r)]
        tab: dict = {}
        for label, sel in (
            ("inside_keep_box", lambda r: info[(r["pile_seed"], r["target"])][1]),
            ("outside_keep_box", lambda r: not info[(r["pile_seed"], r["target"])][1]),
            ("base_blocked_by_pile", lambda r: info[(r["pile_seed"], r["target"])][2]),
            ("base_free", lambda r: not info[(r["pile_seed"], r["target"])][2]),
            ("target_r_xy<0.30", lambda r: np.linalg.norm(info[(r["pile_seed"], r["target"])][0][:2]) < 0.30),
            (
                "target_r_xy_0.30-0.45",
                lambda r: 0.30 <= np.linalg.norm(info[(r["pile_seed"], r["target"])][0][:2]) < 0.45,
            ),
            (
                "target_r_xy_0.45-0.60",
                lambda r: 0.45 <= np.linalg.norm(info[(r["pile_seed"], r["target"])][0][:2]) < 0.60,
            ),
            ("target_r_xy>=0.60", lambda r: np.linalg.norm(info[(r["pile_seed"], r["target"])][0][:2]) >= 0.60),
        ):
            sub = [r for r in rows if sel(r)]
            tab[label] = {"tasks": len(sub), "true": sum(pred(r) for r in sub)}
        out[name] = tab
    return out


# ------------------------------------------------------------------------------------------------- main


def _coarse(stage: str) -> str:
    return stage.split("/")[0]


def main() -> None:
    from diagnosis.records import failed_records, record_arguments, report

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    record_arguments(ap, "reorient_pick", 30)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--survey", action="store_true", help="also tabulate failures by target position over all tasks")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from rb.eval_units import read_results

    folder = Path(args.eval)
    variants = [v for v in args.variants.split(",") if v]
    if "base" not in variants:
        variants.insert(0, "base")
    settings, recs = failed_records(folder, args.grippers.split(","), args.method, args.seed, "reorient_pick", args.n)
    t0 = time.perf_counter()
    jobs = [(r, settings["layout"], settings, variants) for r in recs]
    with spawn_pool(min(args.workers, 2)) as pool:
        rows = list(pool.map(one, jobs))
    summary: dict = {"date": time.strftime("%Y-%m-%d"), "eval": str(folder), "method": args.method, "seed": args.seed}
    for gripper in args.grippers.split(","):
        rs = [r for r in rows if r["gripper"] == gripper and "error" not in r]
        reasons = Counter()
        coarse = Counter()
        what_parts = Counter()
        unreachable = Counter()
        for r in rs:
            for g in r["grasps"]:
                reasons[g["stage"]] += 1
                coarse[_coarse(g["stage"])] += 1
                for h in g.get("hits", []):
                    for part in h["parts"]:
                        what_parts[part] += 1
                if "reachable_32_restarts_no_collision" in g:
                    unreachable["reachable_with_32" if g["reachable_32_restarts_no_collision"] else "unreachable"] += 1
        grasps = [g for r in rs for g in r["grasps"]]
        summary[gripper] = {
            "tasks": len(rs),
            "distinct_piles": len({r["task"].split(":")[0] for r in rs}),
            "reproduced": sum(r["reproduced"] for r in rs),
            "replica_agreement": f"{sum(int(r['replica_agreement'].split('/')[0]) for r in rs)}/{len(grasps)}",
            "grasps": len(grasps),
            "reasons": dict(reasons.most_common()),
            "reasons_coarse": dict(coarse.most_common()),
            "ik_no_solution_kinematics": dict(unreachable),
            "robot_parts_in_collisions": dict(what_parts.most_common()),
            "targets_in_original_keep_box": sum(r["target_in_original_keep_box"] for r in rs),
            "tasks_base_blocked": sum(bool(r["base_blocked"]) for r in rs),
            "tasks_base_blocked_margin0": sum(bool(r["base_blocked_margin0"]) for r in rs),
            "target_x_median": float(np.median([r["target_rel_base"][0] for r in rs])) if rs else None,
            "tasks_with_pickable_grasp": {v: sum(r["pickable"][v] > 0 for r in rs) for v in variants},
            "pickable_grasps": {v: sum(r["pickable"][v] for r in rs) for v in variants},
            "median_normal_tilt_deg_by_coarse": {
                k: float(np.median([g["normal_tilt_deg"] for g in grasps if _coarse(g["stage"]) == k])) for k in coarse
            },
            "median_pregrasp_r_base_xy_by_coarse": {
                k: float(np.median([g["pregrasp_r_base_xy"] for g in grasps if _coarse(g["stage"]) == k]))
                for k in coarse
            },
            "per_task": [
                {
                    k: r[k]
                    for k in (
                        "task",
                        "target_class",
                        "target_rel_base",
                        "target_in_original_keep_box",
                        "base_blocked",
                        "n_grasps",
                        "reproduced",
                        "reasons",
                        "pickable",
                    )
                }
                for r in rs
            ],
        }
        errors = [r for r in rows if r["gripper"] == gripper and "error" in r]
        if errors:
            summary[gripper]["errors"] = errors
    if args.survey:
        records = [r for r in read_results(folder / "results.jsonl") if r["gripper"] in args.grippers.split(",")]
        keys = sorted({(r["pile_seed"], r["target"]) for r in records})
        with spawn_pool(min(args.workers, 2)) as pool:
            info = {(s, t): (xyz, inside, blk) for s, t, xyz, inside, blk in pool.map(survey_one, keys)}
        for gripper in args.grippers.split(","):
            summary[gripper]["survey"] = survey(records, gripper, args.method, args.seed, info)
    summary["wall_s"] = round(time.perf_counter() - t0, 1)
    report(summary, rows, args.json)


if __name__ == "__main__":
    main()
