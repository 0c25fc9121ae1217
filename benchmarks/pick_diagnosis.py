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
import json
import time
from collections import Counter
from pathlib import Path

import mujoco
import numpy as np

from rbcore.process_pool import spawn_pool

VARIANTS = (
    "base",
    "a_final_ignore_pile",
    "a_approach_ignore_pile",
    "b_margin0",
    "b_margin0_thin",
    "c_restarts32",
    "no_self_collision",
    "static",
    "abc",
)
SHOULDER = np.array([0.0, 0.0, 0.333])  # joint 2 axis of the Panda (base at the origin)
_SKIP_SELF = [False]  # no_self_collision: robot-robot contacts are not counted
THIN = 0.01  # m taken off the Panda link capsules' radii in b_margin0_thin


# ------------------------------------------------------------------------------------------------- classification


def _side(name: str, pile_classes: list[str]) -> str:
    if name.startswith(("panda/", "gripper/")):
        return "robot"
    if name.startswith("held/"):
        return "held"
    if name.startswith("target/"):
        return "target"
    if name.startswith("static"):
        return "row"
    if name.startswith("shelf"):
        return "shelf"
    if name == "table":
        return "table"
    if name.startswith("pile"):
        head = name.split("/")[0][len("pile") :]
        return f"pile:{pile_classes[int(head)]}" if head.isdigit() else "pile"
    return name


def _classify(report, pile_classes: list[str]) -> dict:
    """What a collision report's contacts are: the things hit (coarse), the pile classes and the robot parts."""
    what, parts, piles = set(), set(), set()
    for a, b in report.pairs:
        sa, sb = _side(a, pile_classes), _side(b, pile_classes)
        if sa == "robot" and sb == "robot":
            if _SKIP_SELF[0]:
                continue
            what.add("self")
            parts.update((a, b))
            continue
        if sb == "robot" or (sb == "held" and sa != "robot"):
            (a, sa), (b, sb) = (b, sb), (a, sa)
        other = sb.split(":")[0]
        if sb.startswith("pile:"):
            piles.add(sb.split(":", 1)[1])
        if sa == "robot":
            parts.add(a.split("/")[0] + "/" + a.split("/")[1].split("_")[0])
            what.add(other)
        elif sa == "held":
            what.add(f"held~{other}")
    if report.out_of_limits:
        what.add("joint_limits")
    return {"what": sorted(what), "parts": sorted(parts), "piles": sorted(piles), "min_dist": report.min_distance}


_PRIORITY = ("pile", "target", "table", "shelf", "row", "self", "held~pile", "held~table", "held~shelf", "held~row")


def _dominant(reports: list[dict]) -> str:
    c = Counter(w for r in reports for w in r["what"])
    if not c:
        return "unknown"
    top = max(c.values())
    best = [w for w in c if c[w] == top]
    return min(best, key=lambda w: _PRIORITY.index(w) if w in _PRIORITY else len(_PRIORITY))


def _first_invalid(ctx, path: np.ndarray, first: int, last: int, margin: float, pile_classes: list[str]) -> dict:
    """The contacts at the first invalid sample of segments first..last-1 (as :func:`primitives._line_valid`)."""
    step = float(ctx.config.line_check_step)
    for i in range(first, last):
        t = ctx.checker.first_invalid_on_segment(path[i], path[i + 1], step, margin=margin)
        if t is not None:
            q = path[i] + t * (path[i + 1] - path[i])
            out = _classify(ctx.checker.check(q, margin=margin), pile_classes)
            out["segment"] = i
            return out
    return {"what": ["none_found"], "parts": [], "piles": [], "min_dist": None, "segment": None}


def base_contacts(checker, pile_classes: list[str], margin: float | None = None) -> list[str]:
    """What touches the Panda's base capsules (link0, link1: on the z axis, so the same for every configuration)
    in the checker's current state: when anything does, every configuration is invalid."""
    from sim.robot import HOME_Q

    hit = set()
    for a, b in checker.check(HOME_Q, margin=margin).pairs:
        for x, y in ((a, b), (b, a)):
            if x.startswith(("panda/link0", "panda/link1")) and not y.startswith(("panda/", "gripper/")):
                hit.add(_side(y, pile_classes))
    return sorted(hit)


# ------------------------------------------------------------------------------------------------- the funnel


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
                rejected.append(_classify(ctx.checker.check(q), pile_classes))
            return ok

        r = ctx.ik.solve(T_pre, q_init=q_seed, rng=ctx.rng, free_yaw=True, max_restarts=c.ik_restarts, accept=accept)
        out["ik_rejected"] = len(rejected)
        if not r.converged:
            if not rejected:
                return {**out, "stage": "pregrasp_ik_no_solution", "pos_err": r.pos_error, "rot_err": r.rot_error}
            return {
                **out,
                "stage": f"pregrasp_collision/{_dominant(rejected)}",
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
            hit = _first_invalid(ctx, approach, 0, n_free, margin, pile_classes)
            return {**out, "stage": f"approach_collision/{_dominant([hit])}", "hits": [hit]}
        P.set_checker_state(ctx, None, None)
        if ignore_pile_final:
            ctx.checker.ignore_pile(True)
        if not P._line_valid(ctx, approach, n_free, margin=margin):
            hit = _first_invalid(ctx, approach, n_free, len(approach) - 1, margin, pile_classes)
            return {**out, "stage": f"approach_final_collision/{_dominant([hit])}", "hits": [hit]}
        ctx.checker.ignore_pile(static)
        q_grasp = approach[-1]
        T_tcp_obj = pose_mul(pose_inv(ctx.ik.fk(q_grasp)), T_world_obj)
        lift = P.straight_line(ctx, q_grasp, P.translate_world(ctx.ik.fk(q_grasp), np.array([0.0, 0.0, c.lift_height])))
        if lift is None:
            return {**out, "stage": "lift_ik"}
        P.set_checker_state(ctx, None, None)
        if not P._line_valid(ctx, lift, 1):
            hit = _first_invalid(ctx, lift, 1, len(lift) - 1, 0.0, pile_classes)
            P.set_checker_state(ctx, T_world_obj, None)
            return {**out, "stage": f"lift_robot_collision/{_dominant([hit])}", "hits": [hit]}
        P.set_checker_state(ctx, None, T_tcp_obj)
        first = int(np.ceil(c.lift_free / c.cartesian_step))
        lm = -float(c.lift_penetration)
        if not P._line_valid(ctx, lift, first, margin=lm):
            hit = _first_invalid(ctx, lift, first, len(lift) - 1, lm, pile_classes)
            P.set_checker_state(ctx, T_world_obj, None)
            return {**out, "stage": f"lift_object_collision/{_dominant([hit])}", "hits": [hit]}
        P.set_checker_state(ctx, T_world_obj, None)
        return {**out, "stage": "ok"}


def _geometry(T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, pregrasp: float, min_outward: float) -> dict:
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


# ------------------------------------------------------------------------------------------------- variants


class _Variant:
    """Temporarily changes a context (config, checker margin, robot capsule radii) for a variant."""

    def __init__(self, ctx, name: str):
        self.ctx, self.name = ctx, name

    def __enter__(self):
        from rb import pipeline

        ctx, n = self.ctx, self.name
        self.saved = (ctx.config, ctx.checker.margin)
        self.sizes = None
        self.unpatch = False
        if n in ("c_restarts32", "abc"):
            ctx.config = pipeline._with_restarts(ctx.config, 32)
        if n == "static":
            ctx.config = ctx.config.copy_and_resolve_references()
            ctx.config.pick_checks = "static"
        if n in ("b_margin0", "b_margin0_thin", "abc"):
            ctx.checker.margin = 0.0
        if n == "b_margin0_thin":
            m = ctx.checker.model
            ids = [i for i, nm in enumerate(ctx.checker._names) if nm.startswith("panda/link")]
            self.sizes = (ids, m.geom_size[ids, 0].copy())
            m.geom_size[ids, 0] = np.maximum(m.geom_size[ids, 0] - THIN, 0.01)
        if n == "no_self_collision":
            # The checker's contact count with robot-robot contacts left out (explicit pairs cannot be switched off
            # by their margin: MuJoCo's capsule collider reports contacts beyond a negative margin).
            ch = ctx.checker
            robot = np.array([nm.startswith(("panda/", "gripper/")) for nm in ch._names])

            def collide(q, margin, ch=ch, robot=robot):
                used = ch.margin if margin is None else margin
                ch._apply_margin(used)
                d = ch.data
                d.qpos[ch._qadr] = q
                mujoco.mj_kinematics(ch.model, d)
                mujoco.mj_collision(ch.model, d)
                ch.n_checks += 1
                g = d.contact.geom[: d.ncon]
                keep = ~(robot[g[:, 0]] & robot[g[:, 1]])
                return int(np.count_nonzero((d.contact.dist[: d.ncon] < used) & keep))

            ch._collide = collide
            self.unpatch = True
            _SKIP_SELF[0] = True
        return {
            "ignore_pile_final": n in ("a_final_ignore_pile", "abc"),
            "ignore_pile_approach": n == "a_approach_ignore_pile",
        }

    def __exit__(self, *exc):
        self.ctx.config, self.ctx.checker.margin = self.saved
        if self.sizes is not None:
            ids, r = self.sizes
            self.ctx.checker.model.geom_size[ids, 0] = r
        if self.unpatch:
            del self.ctx.checker._collide
            _SKIP_SELF[0] = False
        self.ctx.checker.ignore_pile(False)


# ------------------------------------------------------------------------------------------------- one task


def one(args: tuple[dict, str, dict, list[str]]) -> dict:
    """Reruns one record's task to its pile-grasp check and diagnoses every pile grasp."""
    rec, layout, config_raw, variants = args
    t0 = time.perf_counter()
    from ml_collections import ConfigDict

    from plan import primitives
    from rb import pipeline, reorient_methods
    from rbcore.geometry import pose_mul
    from sim import pile as pile_lib
    from sim.robot import HOME_Q

    config = ConfigDict(json.loads(json.dumps(config_raw["config"])))
    config.methods = reorient_methods.default_config()
    for name, block in config_raw.get("methods", {}).items():
        base = reorient_methods.base_method(name)
        if name == base:
            config.methods[base] = ConfigDict(block)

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
        g = {"i": gi, **_geometry(T, G, c.pregrasp_distance, c.min_outward_approach)}
        # the real pick on a fixed stream, then the funnel on the same stream
        ctx.rng = np.random.default_rng([rec["run_seed"], gi, 99])
        ok_real = primitives.plan_pick_uncached(ctx, T, G, HOME_Q, free_yaw=True) is not None
        for v in variants:
            ctx.rng = np.random.default_rng([rec["run_seed"], gi, 99])
            with _Variant(ctx, v) as flags:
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
    from sim.grippers import DEFAULT_GRIPPER

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--eval", default="docs/eval", help="an rb eval folder (results.jsonl, settings.json)")
    ap.add_argument("--grippers", default=DEFAULT_GRIPPER, help="comma-separated")
    ap.add_argument("--method", default="reorientbot")
    ap.add_argument("--seed", type=int, default=0, help="run seed of the records rerun")
    ap.add_argument("--n", type=int, default=30, help="reorient_pick records per gripper (the first ones)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--survey", action="store_true", help="also tabulate failures by target position over all tasks")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from rb.eval_units import read_results

    folder = Path(args.eval)
    settings = json.loads((folder / "settings.json").read_text())
    variants = [v for v in args.variants.split(",") if v]
    if "base" not in variants:
        variants.insert(0, "base")
    recs = []
    for gripper in args.grippers.split(","):
        recs += [
            r
            for r in read_results(folder / "results.jsonl")
            if r["gripper"] == gripper
            and r["method"] == args.method
            and r["run_seed"] == args.seed
            and r["failure_stage"] == "reorient_pick"
        ][: args.n]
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
    print(json.dumps(summary, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
