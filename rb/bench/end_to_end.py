"""The pipeline end to end on evaluation piles: success rates, planning time per arm motion and per task, checks/s.

Piles are simulated per seed unless a pile folder is given. One process, one thread: planning is single-core.
"""

import statistics
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim.grippers import GripperSpec


def _percentiles(values: list[float]) -> dict:
    import numpy as np

    if not values:
        return {"n": 0}
    a = np.asarray(values)
    return {"n": len(values), "median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def checks_per_second(ts, n: int = 5000, seed: int = 0) -> float:
    """Collision checks/s at uniform random configurations in the planning scene of ``ts`` (a
    :class:`sim.task.TaskScene`)."""
    import numpy as np

    from plan.collision import CollisionChecker
    from plan.planning_scene import PlanningScene, pile_heightmap
    from sim.robot import JOINT_LIMITS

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


def bench_pipeline(
    n: int,
    first_seed: int,
    face: str,
    gripper: "GripperSpec",
    seed: int,
    pile_dir: str | None,
    per_task: bool,
    config,
    overrides: list[str],
) -> dict:
    """Runs the pipeline with the heuristic baseline (``config``: :func:`rb.pipeline.default_config` with
    ``overrides``) on the tasks of seeds ``first_seed`` .. ``first_seed + n - 1`` with goal ``face`` ("cycle": the
    faces in turn); the first five tasks' scenes also time collision checks."""
    from rb import pipeline
    from rbcore.errors import ConfigError, unknown
    from sim import shelf, task

    if face != "cycle" and face not in shelf.FACES:
        raise ConfigError(unknown("goal face", face, ("cycle", *shelf.FACES)))
    results: list[pipeline.TaskResult] = []
    cps: list[float] = []
    t_start = time.perf_counter()
    for k in range(n):
        t = task.Task(first_seed + k, shelf.FACES[k % len(shelf.FACES)] if face == "cycle" else face)
        ts = task.build_task_scene(t, gripper, pile_dir=Path(pile_dir) if pile_dir else None)
        if k < 5:
            cps.append(checks_per_second(ts))
        results.append(pipeline.run_task(ts, seed=seed, config=config))
    direct = [r for r in results if r.direct]
    needs = [r for r in results if not r.direct]
    motions = [t for r in results for t in r.arm_motion_times]
    out = {
        "gripper": gripper.name,
        "overrides": overrides,
        "tasks": f"seeds {first_seed}..{first_seed + n - 1}, face {face}",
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
    if per_task:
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
    return out
