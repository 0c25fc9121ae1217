"""Planning benchmarks on the CPU: IK solve rate and time, collision checks per second, RRT-Connect queries.

Planning is single-core and runs in every task and label; these time its three parts apart from any pipeline.
"""

import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim.collision_models import CollisionModel
    from sim.grippers import GripperSpec


def bench_plan(n_ik: int, n_checks: int, n_queries: int, collision: "CollisionModel") -> dict:
    """IK of every gripper (``n_ik`` poses per mode), ``n_checks`` collision checks and ``n_queries`` RRT-Connect
    queries in a fixed scene (:func:`_scene`), the robot colliding as ``collision``."""
    from sim.grippers import GRIPPERS

    return {
        "robot_collision": collision.name,
        "ik": {name: bench_ik(g, n_ik) for name, g in GRIPPERS.items()},
        "collision": bench_checks(n_checks, collision),
        "planning": bench_queries(n_queries, collision),
    }


def bench_ik(gripper: "GripperSpec", n: int, seed: int = 0) -> dict:
    """Success rate and time per solve on poses from FK of uniform random configurations."""
    import numpy as np

    from plan.ik import IKSolver
    from sim.robot import JOINT_LIMITS

    solver = IKSolver(gripper)
    rng = np.random.default_rng(seed)
    targets = [solver.fk(q) for q in rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n, 7))]
    out = {}
    for free_yaw in (False, True):
        t0 = time.perf_counter()
        results = [solver.solve(T, rng=rng, free_yaw=free_yaw) for T in targets]
        dt = time.perf_counter() - t0
        out["free_yaw" if free_yaw else "full_pose"] = {
            "success_rate": float(np.mean([r.converged for r in results])),
            "ms_per_solve": 1e3 * dt / n,
            "mean_restarts": float(np.mean([r.restarts for r in results])),
        }
    return out


def _scene(collision: "CollisionModel"):
    """A fixed planning scene: a wall and two raised blocks of height field standing in for a pile, the robot
    colliding as ``collision``."""
    import numpy as np

    from plan.planning_scene import Box, PlanningScene

    hm = np.zeros((128, 128), np.float32)
    hm[30:70, 40:90] = 0.12
    hm[80:100, 20:60] = 0.06
    return PlanningScene(heightmap=hm, boxes=(Box("wall", (0.5, 0.0, 0.15), (0.2, 0.02, 0.15)),), collision=collision)


def bench_checks(n: int, collision: "CollisionModel", seed: int = 0) -> dict:
    """Collision checks per second at uniform random configurations (shelf, pile height field, wall)."""
    import numpy as np

    from plan.collision import CollisionChecker
    from sim.robot import JOINT_LIMITS

    cc = CollisionChecker(_scene(collision))
    qs = np.random.default_rng(seed).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n, 7))
    t0 = time.perf_counter()
    valid = [cc.is_valid_unbounded(q) for q in qs]
    dt = time.perf_counter() - t0
    return {"checks_per_s": n / dt, "us_per_check": 1e6 * dt / n, "valid_fraction": float(np.mean(valid))}


def bench_queries(n: int, collision: "CollisionModel", seed: int = 0) -> dict:
    """RRT-Connect queries between random collision-free cup-down configurations around the wall and pile."""
    import numpy as np

    from plan.primitives import MotionContext
    from rbcore.geometry import quat_from_two_vectors
    from sim.robot import HOME_Q

    down = quat_from_two_vectors(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))
    rng = np.random.default_rng(seed)
    ctx = MotionContext.for_scene(_scene(collision), rng)
    cc, ik, planner = ctx.checker, ctx.ik, ctx.planner
    times: list[float] = []
    lengths: list[float] = []
    checks: list[int] = []
    statuses: list[str] = []
    while len(times) < n:
        qs = []
        for _ in range(2):
            pos = rng.uniform([0.3, -0.35, 0.05], [0.7, 0.35, 0.4])
            r = ik.solve(np.array([*pos, *down]), q_init=HOME_Q, rng=rng, free_yaw=True, accept=cc.is_valid)
            if r.converged:
                qs.append(r.q)
        if len(qs) < 2:
            continue
        res = planner.plan(qs[0], qs[1], seed=len(times))
        statuses.append(str(res.status.value))
        times.append(res.planning_time)
        checks.append(res.n_checks)
        if res.success:
            lengths.append(res.length)
    t = np.array(times)
    return {
        "n": n,
        "success_rate": float(np.mean([s == "exact" for s in statuses])),
        "time_median_s": float(np.median(t)),
        "time_p90_s": float(np.percentile(t, 90)),
        "checks_median": float(np.median(checks)),
        "length_median_rad": float(np.median(lengths)) if lengths else None,
    }
