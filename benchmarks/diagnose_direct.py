"""Why direct pick-and-place cannot even start: a funnel over the pre-grasps of the goal grasps, per task.

For every task of the evaluation set (``rb eval``'s: task seeds x 3 faces, visibility-filtered targets) and each of
its goal grasps mapped onto the target where it lies in the pile, the pre-grasp (``pregrasp_distance`` back along
the suction axis) passes these tests in turn; a task counts at the last test that some goal grasp passes:

1. ``axis``: the suction axis does not point back at the robot base and the pre-grasp is above the table;
2. ``ik``: a free-yaw IK of the pre-grasp converges (no collision test);
3. ``free_of_robot_table_shelf``: some IK solution is free of self-collision, the table, the shelf and its row
   (the pile left out: the original work's leniency);
4. ``free_of_pile``: some IK solution is also free of the pile's other objects (what the planner demands).

Run ``python benchmarks/diagnose_direct.py [--tasks 0:200] [--gripper i_shape] [--robot-collision capsules]
[--piles DIR] [--workers N] [--json out.json]``; ``--piles`` is an ``rb eval`` output folder's ``piles`` (or a
``rb generate piles`` folder).
"""

import argparse
import json
import os
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rbcore.process_pool import spawn_pool

if TYPE_CHECKING:
    from sim.grippers import GripperSpec

STAGES = ("none", "axis", "ik", "free_of_robot_table_shelf", "free_of_pile")


def _funnel(args: tuple[int, "GripperSpec", str, str | None, str]) -> list[tuple[str, str, str]]:
    """(task, target class, furthest stage) for the three faces of one task seed."""
    from plan import primitives
    from rb import eval_tasks, pipeline, task_execution
    from rbcore.errors import SceneError
    from rbcore.geometry import pose_mul
    from sim import shelf, task
    from sim.robot import HOME_Q

    seed, gripper, own_dir, pile_dir, collision = args
    pile_seed = eval_tasks.FIRST_EVAL_PILE + seed
    p = eval_tasks.load_pile(pile_seed, pile_dir, own_dir)
    try:
        target = task.choose_target(p, task.Task(pile_seed, shelf.FACES[0]))
    except SceneError:  # no visible target: not a task of the evaluation (rb eval leaves the seed out too)
        return []
    out = []
    for face in shelf.FACES:
        ts = task.build_task_scene(task.Task(pile_seed, face, target), gripper, pile=p, collision=collision)
        c = pipeline.default_config()
        c.robot_collision = collision
        rng = np.random.default_rng(0)
        run = task_execution.TaskRun(ts, ts.new_data(pipeline.start_configuration(gripper, c)), None, c, None)  # type: ignore[arg-type]
        T0 = run.target_pose()
        ctx, _ = pipeline._context(run, rng, T0)
        goal = pipeline.goal_grasps(ts, run.d, rng, c.grasps)
        best = 0
        for gi in range(len(goal)):
            T = pose_mul(T0, goal.T_obj_tcp[gi])
            pre = primitives.translate_local(T, np.array([0.0, 0.0, -c.primitives.pregrasp_distance]))
            if not primitives.reachable_approach(T, c.primitives.min_outward_approach):
                continue
            if primitives.tcp_point_blocked(ctx, pre):
                continue
            best = max(best, 1)
            ctx.checker.set_target_pose(T0)
            ctx.checker.detach()
            r = ctx.ik.solve(pre, q_init=HOME_Q, rng=rng, free_yaw=True, max_restarts=c.primitives.ik_restarts)
            if not r.converged:
                continue
            best = max(best, 2)
            ctx.checker.ignore_pile(True)
            r = ctx.ik.solve(pre, q_init=HOME_Q, rng=rng, free_yaw=True, max_restarts=8, accept=ctx.checker.is_valid)
            ctx.checker.ignore_pile(False)
            if not r.converged:
                continue
            best = max(best, 3)
            if (
                ctx.checker.is_valid(r.q)
                or ctx.ik.solve(
                    pre, q_init=HOME_Q, rng=rng, free_yaw=True, max_restarts=8, accept=ctx.checker.is_valid
                ).converged
            ):
                best = 4
                break
        out.append((f"{seed}:{face}", ts.target_class, STAGES[best]))
    return out


def main() -> None:
    """Runs the funnel and prints (and optionally writes) JSON."""
    from rb import eval_tasks
    from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL
    from sim.grippers import DEFAULT_GRIPPER, GRIPPERS, gripper

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="0:200")
    p.add_argument("--gripper", default=DEFAULT_GRIPPER, choices=sorted(GRIPPERS))
    p.add_argument("--robot-collision", default=DEFAULT_COLLISION_MODEL, choices=sorted(COLLISION_MODELS))
    p.add_argument("--piles", default=None, help="a pile folder (default: simulate into --work)")
    p.add_argument("--work", default="/tmp/diagnose_direct", help="where simulated piles are kept")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    seeds = eval_tasks.parse_task_seeds(a.tasks)
    t0 = time.perf_counter()
    jobs = [(s, gripper(a.gripper), a.work, a.piles, a.robot_collision) for s in seeds]
    with spawn_pool(a.workers) as pool:
        rows = [row for rows in pool.map(_funnel, jobs) for row in rows]
    counts = Counter(stage for _, _, stage in rows)
    reached = {s: sum(counts[t] for t in STAGES[i:]) for i, s in enumerate(STAGES) if i > 0}
    result = {
        "benchmark": "direct pick-and-place pre-grasp funnel",
        "date": time.strftime("%Y-%m-%d"),
        "gripper": a.gripper,
        "robot_collision": a.robot_collision,
        "tasks": len(rows),
        "wall_s": round(time.perf_counter() - t0, 1),
        "furthest_stage": {s: counts[s] for s in STAGES},
        "tasks_passing": reached,
        "per_task": rows,
    }
    text = json.dumps(result, indent=1)
    print(json.dumps({k: v for k, v in result.items() if k != "per_task"}, indent=1))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
