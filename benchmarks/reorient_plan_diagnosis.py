"""Why the learned method's chosen poses cannot be reached and put down: a ``reorient_plan`` failure, stage by stage.

For the records of an ``rb eval`` folder whose learned method failed at ``reorient_plan``, the task is rebuilt as
:mod:`benchmarks.rest_fidelity` does and run again through :func:`rb.pipeline.run_task` (same method, run seed and
pipeline config as the evaluation, ``try_direct=False``). Every transport the method plans (pile -> candidate pose)
is watched: when :func:`plan.transport.plan_transport` returns no plan, :func:`plan.transport.diagnose_transport`
says for each pile grasp it was given the first stage that fails with a free yaw at the pick and at the put
(``pick_*``, ``place_ik``: no IK at the pre-put or put, ``place_approach``: the straight descent, ``transport``:
pick and put each plan, but not with one yaw, or an RRT failed). Per pose, the furthest stage over its grasps.

Usage: ``python benchmarks/reorient_plan_diagnosis.py --eval DIR [--grippers i_shape] [--n 41] [--workers 2]
[--json out.json]``
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np

from rbcore.process_pool import spawn_pool


def one(args: tuple[dict, str, dict]) -> dict:
    """Reruns one record's task and diagnoses every transport that did not plan."""
    rec, layout, config_raw = args
    t0 = time.perf_counter()
    from diagnosis.records import pipeline_config

    from plan import transport as transport_lib
    from plan.grasps import GraspSet
    from rb import pipeline
    from sim.robot import HOME_Q

    config = pipeline_config(config_raw)

    from rest_fidelity import task_scene  # benchmarks/ is on the path of a script run from it

    ts = task_scene(rec, layout)
    poses: list[dict] = []
    real = transport_lib.plan_transport

    def spy(ctx, T_from, T_to, grasps, offset, q_start, order=None, q_seed=None, pick_first=False):
        plan = real(ctx, T_from, T_to, grasps, offset, q_start, order=order, q_seed=q_seed, pick_first=pick_first)
        if not pick_first:  # the learned method's reorientations only (the regrasp to the goal puts yaw-first)
            return plan
        row: dict = {"planned": plan is not None, "pose": np.round(np.asarray(T_to), 4).tolist()}
        if plan is None:
            idx = list(range(len(grasps))) if order is None else list(order)
            sub = GraspSet(*(np.asarray(a)[idx] for a in grasps))
            seed = np.asarray(HOME_Q if q_seed is None else q_seed)
            stages = transport_lib.diagnose_transport(ctx, T_from, T_to, sub, offset, seed, np.random.default_rng(7))
            row.update(
                n_grasps=len(idx),
                stages=dict(Counter(stages)),
                furthest=transport_lib.furthest_stage(stages),
            )
        poses.append(row)
        return plan

    transport_lib.plan_transport = spy
    try:
        res = pipeline.run_task(ts, method=rec["method"], seed=rec["run_seed"], config=config, try_direct=False)
    finally:
        transport_lib.plan_transport = real
    return {
        "task": rec["task"],
        "gripper": rec["gripper"],
        "target_class": ts.target_class,
        "rerun_stage": res.failure_stage,
        "poses": poses,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    from diagnosis.records import failed_records, record_arguments, report

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    record_arguments(ap, "reorient_plan", 1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    folder = Path(args.eval)
    settings, recs = failed_records(folder, args.grippers.split(","), args.method, args.seed, "reorient_plan", args.n)
    t0 = time.perf_counter()
    with spawn_pool(args.workers) as pool:
        rows = list(pool.map(one, [(r, settings["layout"], settings) for r in recs]))
    summary: dict = {"date": time.strftime("%Y-%m-%d"), "eval": str(folder), "method": args.method, "seed": args.seed}
    for gripper in args.grippers.split(","):
        rs = [r for r in rows if r["gripper"] == gripper]
        failed = [p for r in rs for p in r["poses"] if not p["planned"]]
        grasp_stages: Counter = Counter()
        for p in failed:
            grasp_stages.update(p["stages"])
        summary[gripper] = {
            "tasks": len(rs),
            "reproduced": sum(r["rerun_stage"] == "reorient_plan" for r in rs),
            "poses_failed": len(failed),
            "furthest_stage_per_pose": dict(Counter(p["furthest"] for p in failed).most_common()),
            "stage_per_grasp": dict(grasp_stages.most_common()),
            "per_task_furthest": {
                r["task"]: dict(Counter(p["furthest"] for p in r["poses"] if not p["planned"])) for r in rs
            },
        }
    summary["wall_s"] = round(time.perf_counter() - t0, 1)
    report(summary, rows, args.json)


if __name__ == "__main__":
    main()
