"""Pipeline benchmark on evaluation piles: success rates, planning time per arm motion and per task, checks/s.

Run ``python benchmarks/bench_pipeline.py [--n 50] [--first-seed 1000] [--face cycle|front|right|left]
[--gripper i_shape] [--seed 0] [--piles DIR] [--config.FIELD=VALUE ...]``; prints one JSON object. Overrides
are fields of :func:`rb.pipeline.default_config` (e.g. ``--config.primitives.ik_restarts=4``). Piles are
simulated per seed unless a pile folder is given. One process, one thread (planning is single-core).
"""

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from plan.collision import CollisionChecker, PlanningScene, pile_heightmap
from rb import pipeline
from rb.config import apply_overrides, split_overrides
from sim import shelf, task
from sim.robot import JOINT_LIMITS


def _percentiles(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    a = np.asarray(values)
    return {"n": len(values), "median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def checks_per_second(ts: task.TaskScene, n: int = 5000, seed: int = 0) -> float:
    """Collision checks/s at uniform random configurations in a task's planning scene."""
    d = ts.new_data()
    ps = PlanningScene(
        gripper=ts.gripper,
        heightmap=pile_heightmap(ts.world, d, exclude=(ts.target,)),
        target_class=ts.target_class,
        T_world_target=ts.world.object_poses(d)[ts.target],
        static_objects=tuple((ts.goal.class_name, p) for p in ts.goal.row_poses),
    )
    cc = CollisionChecker(ps)
    qs = np.random.default_rng(seed).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n, 7))
    t0 = time.perf_counter()
    for q in qs:
        cc.is_valid_unbounded(q)
    return n / (time.perf_counter() - t0)


def main() -> None:
    """Runs the benchmark and prints JSON."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--n", type=int, default=50)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--face", default="cycle", choices=["cycle", *shelf.FACES])
    p.add_argument("--gripper", default="i_shape")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--piles", default=None)
    p.add_argument("--per-task", action="store_true", help="also list every task's result")
    rest, overrides = split_overrides(sys.argv[1:])
    a = p.parse_args(rest)
    config = apply_overrides(pipeline.default_config(), overrides)
    results: list[pipeline.TaskResult] = []
    cps: list[float] = []
    t_start = time.perf_counter()
    for k in range(a.n):
        face = shelf.FACES[k % len(shelf.FACES)] if a.face == "cycle" else a.face
        t = task.Task(a.first_seed + k, face)
        ts = task.build_task_scene(t, a.gripper, pile_dir=Path(a.piles) if a.piles else None)
        if k < 5:
            cps.append(checks_per_second(ts))
        results.append(pipeline.run_task(ts, seed=a.seed, config=config))
    n = len(results)
    direct = [r for r in results if r.direct]
    needs = [r for r in results if not r.direct]
    motions = [t for r in results for t in r.arm_motion_times]
    out = {
        "benchmark": "pipeline (heuristic baseline)",
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"processor": platform.processor() or platform.machine(), "python": platform.python_version()},
        "gripper": a.gripper,
        "overrides": overrides,
        "tasks": f"seeds {a.first_seed}..{a.first_seed + a.n - 1}, face {a.face}",
        "n_tasks": n,
        "wall_s": round(time.perf_counter() - t_start, 1),
        "collision_checks_per_s": round(statistics.median(cps), 1),
        "direct_planned": len(direct),
        "direct_success": sum(r.success for r in direct),
        "needs_reorientation": len(needs),
        "reorientation_executed": sum(r.reoriented for r in needs),
        "regrasp_planned_after_reorientation": sum(bool(r.reorient_success) for r in needs),
        "heuristic_success": sum(r.success for r in needs),
        "overall_success": sum(r.success for r in results),
        "success_rate_direct_of_all": len(direct) and sum(r.success for r in direct) / n,
        "success_rate_heuristic_of_needing": (sum(r.success for r in needs) / len(needs)) if needs else None,
        "success_rate_overall": sum(r.success for r in results) / n,
        "planning_s_per_arm_motion_rrt": _percentiles(motions),
        "planning_s_per_task": _percentiles([r.planning_time for r in results]),
        "planning_s_per_task_success": _percentiles([r.planning_time for r in results if r.success]),
        "execution_s_per_task_success": _percentiles([r.execution_time for r in results if r.success]),
        "trajectory_rad_per_task_success": _percentiles([r.trajectory_length for r in results if r.success]),
    }
    counts: dict[str, int] = {}
    for r in results:
        if r.failure:
            key = "placed off the goal" if "ADD-S" in r.failure else r.failure.split(" (")[0]
            counts[key] = counts.get(key, 0) + 1
    out["failures"] = counts
    if a.per_task:
        out["per_task"] = [
            {
                "task": r.task,
                "target": r.target_class,
                "direct": r.direct,
                "reoriented": r.reoriented,
                "success": r.success,
                "auc": round(r.adds_auc, 3),
                "planning_s": round(r.planning_time, 3),
                "execution_s": round(r.execution_time, 2),
                "trajectory_rad": round(r.trajectory_length, 2),
                "failure": r.failure,
            }
            for r in results
        ]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
