"""Why a reorientation comes to rest elsewhere than its label's drop says: the same release in other drop worlds.

For each task of an ``rb eval`` folder that a method reoriented, the task is run again (same method and run seed)
and the object's pose when the cup let go is recorded; the release is then settled in

* ``label``: the drop world of the labels (:func:`sim.drops.default_config`: one convex hull, the world's box
  table and solver caps), which the pickable scorer's datasets are settled in;
* ``label_pieces``: the same with the object's convex pieces instead of their hull;
* ``batched``: the batched engines' drop world (:func:`sim.drops.batched_config`: one hull on a plane, 4 / 8 solver
  iterations), which labelled the datasets before 2026-12-17;
* ``batched_pieces``: the same with the pieces;
* ``task_world``: the task's own world (pile, shelf, row) with the arm parked at home, no cup;

and each rest is compared with the executed one by its resting face (:func:`sim.drops.resting_face`). Where only
``task_world`` agrees, the pile or the world's contact model matters; where none does, the cup's release and retreat
move the object.

Usage: ``python benchmarks/rest_fidelity.py --eval docs/eval --gripper i_shape --method reorientbot --n 40
[--workers 2] [--json out.json]``

``--offline`` reruns nothing: records written since 2026-12-17 carry the planned, released and rested poses
(``rest_*_pose``), and every reorientation of the folder (all run seeds; ``--n`` ignored) is settled again in the drop
worlds from them (``task_world`` only with ``--task-world``: it rebuilds each task's scene). Each world is scored from
the planned release (what a label simulates) and from the pose at release. ``--jitter N`` also settles each planned
release N times moved by 1 mm and turned by 1 deg: how many labels' drops are stable, and how often the stable ones
match execution.
"""

import argparse
import json
from pathlib import Path

import numpy as np

from rbcore.process_pool import spawn_pool

WORLDS = ("label", "label_pieces", "batched", "batched_pieces", "task_world")


def _settle_in_task_world(ts, release: np.ndarray) -> np.ndarray:
    from plan import execute
    from sim.robot import HOME_Q
    from sim.settle import SettleParams, WindowSettle

    d = ts.new_data(HOME_Q)
    poses = ts.world.object_poses(d)
    poses[ts.target] = release
    ts.world.set_object_poses(d, poses)
    m = ts.world.model
    params = SettleParams()
    tracker = WindowSettle(1, params)
    steps = max(1, round(params.window / m.opt.timestep))
    while d.time < params.horizon:
        execute.hold(m, d, HOME_Q, steps * m.opt.timestep)
        if tracker.update(ts.world.object_poses(d)[ts.target][None])[0]:
            break
    return ts.world.object_poses(d)[ts.target]


def task_scene(rec: dict, layout: str):
    """The task scene of an ``rb eval`` record, its pile simulated from the seed with the current pile config."""
    from sim import pile as pile_lib
    from sim import shelf, task

    return task.build_task_scene(
        task.Task(rec["pile_seed"], rec["face"], rec["target"]),
        rec["gripper"],
        pile=pile_lib.simulate_pile(rec["pile_seed"]),
        shelf_config=shelf.layout_config(layout),
    )


def one(args: tuple[dict, str]) -> dict:
    """Reruns one record's task and settles its release in each of :data:`WORLDS`."""
    rec, layout = args
    from rb import pipeline
    from sim import drops

    ts = task_scene(rec, layout)
    seen: dict[str, np.ndarray] = {}
    real = drops.rest_agreement

    def spy(class_name, planned, actual, released=None):
        seen.update(actual=np.asarray(actual), released=np.asarray(released))
        return real(class_name, planned, actual, released)

    drops.rest_agreement = spy
    try:
        pipeline.run_task(ts, method=rec["method"], seed=rec["run_seed"], try_direct=False)
    finally:
        drops.rest_agreement = real
    out = {"task": rec["task"], "target_class": ts.target_class, "reoriented": bool(seen)}
    if not seen:
        return out
    rel, cls = seen["released"], ts.target_class
    configs = {"label": drops.default_config(), "batched": drops.batched_config()}
    for name in list(configs):
        configs[f"{name}_pieces"] = configs[name].copy_and_resolve_references()
        configs[f"{name}_pieces"].collision = "pieces"
    rests = {w: drops.settle_c(cls, rel[None], config=c).poses[0] for w, c in configs.items()}
    rests["task_world"] = _settle_in_task_world(ts, rel)
    actual = int(drops.resting_face(seen["actual"][None])[0])
    out.update({w: int(drops.resting_face(r[None])[0]) == actual for w, r in rests.items()})
    return out


def _settle_world(args: tuple[str, str, np.ndarray]) -> np.ndarray:
    from sim import drops

    world, cls, poses = args
    c = drops.default_config() if world.startswith("label") else drops.batched_config()
    if world.endswith("_pieces"):
        c.collision = "pieces"
    return drops.settle_c(cls, poses, config=c).poses


def offline(recs: list[dict], workers: int) -> dict:
    """Same-face rates (%) and median position errors (m) of the records' reorientations in each drop world but the
    task's, from the planned release and from the pose at release."""
    from sim import drops

    recs = [r for r in recs if r.get("rest_planned_pose") is not None]
    worlds = [w for w in WORLDS if w != "task_world"]
    actual = np.array([r["rest_actual_pose"] for r in recs])
    faces = drops.resting_face(actual) if recs else np.zeros(0, int)
    jobs, keys = [], []
    for w in worlds:
        for start in ("planned", "released"):
            for cls in sorted({r["target_class"] for r in recs}):
                idx = [i for i, r in enumerate(recs) if r["target_class"] == cls and r[f"rest_{start}_pose"]]
                if idx:
                    jobs.append((w, cls, np.array([recs[i][f"rest_{start}_pose"] for i in idx])))
                    keys.append((w, start, idx))
    with spawn_pool(workers) as pool:
        rests = list(pool.map(_settle_world, jobs))
    out: dict = {"reorientations": len(recs)}
    for w in worlds:
        for start in ("planned", "released"):
            same, err = [], []
            for (kw, ks, idx), rest in zip(keys, rests, strict=True):
                if (kw, ks) == (w, start):
                    same += list(drops.resting_face(rest) == faces[idx])
                    err += list(np.linalg.norm(rest[:, :2] - actual[idx, :2], axis=1))
            out[f"{w}_from_{start}"] = {
                "n": len(same),
                "same_face_pct": round(100.0 * float(np.mean(same)), 1) if same else None,
                "median_position_error_m": round(float(np.median(err)), 4) if err else None,
            }
    return out


def _task_world_rest(args: tuple[dict, str]) -> dict:
    """Settles one record's planned and released poses in its task's world (arm at home, no cup)."""
    from sim import drops

    rec, layout = args
    ts = task_scene(rec, layout)
    actual = np.asarray(rec["rest_actual_pose"], dtype=float)
    face = int(drops.resting_face(actual[None])[0])
    out = {"label": bool(rec["rest_same_face"])}
    for start in ("planned", "released"):
        rest = _settle_in_task_world(ts, np.asarray(rec[f"rest_{start}_pose"], dtype=float))
        out[start] = int(drops.resting_face(rest[None])[0]) == face
        out[f"{start}_error"] = float(np.linalg.norm(rest[:2] - actual[:2]))
    return out


def offline_task_world(recs: list[dict], layout: str, workers: int) -> dict:
    """Same-face rates (%) of the records' reorientations settled again in their own task's world (pile, shelf,
    row; the arm parked at home, no cup), from the planned release and from the pose at release; and of those the
    labels' drop got wrong, how many the task world gets right (if few: the cup, not the world, moved them)."""
    recs = [r for r in recs if r.get("rest_released_pose") is not None]
    with spawn_pool(workers) as pool:
        rows = list(pool.map(_task_world_rest, [(r, layout) for r in recs], chunksize=4))
    wrong = [r for r in rows if not r["label"]]
    out: dict = {"n": len(rows), "labels_same_face_pct": round(100.0 * float(np.mean([r["label"] for r in rows])), 1)}
    for start in ("planned", "released"):
        out[f"from_{start}"] = {
            "same_face_pct": round(100.0 * float(np.mean([r[start] for r in rows])), 1),
            "median_position_error_m": round(float(np.median([r[f"{start}_error"] for r in rows])), 4),
            "right_where_the_label_is_wrong": [sum(r[start] for r in wrong), len(wrong)],
        }
    return out


def jitter_stability(recs: list[dict], n: int = 4, shift: float = 0.001, turn_deg: float = 1.0, seed: int = 0) -> dict:
    """Whether the labels' drop of each recorded planned release is stable: the same face after ``n`` releases moved
    by ``shift`` (m, per axis, normal) and turned by ``turn_deg`` (normal, random axes); and how often the stable and
    the unstable ones match the executed rest."""
    from rbcore.geometry import axis_angle_to_quat, quat_mul
    from sim import drops

    recs = [r for r in recs if r.get("rest_planned_pose") is not None]
    rng = np.random.default_rng(seed)
    rows = []
    for r in recs:
        p = np.asarray(r["rest_planned_pose"], dtype=float)
        moved = np.repeat(p[None], n, axis=0)
        moved[:, :3] += rng.normal(0.0, shift, (n, 3))
        axes = rng.normal(size=(n, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        moved[:, 3:] = quat_mul(axis_angle_to_quat(axes, np.radians(rng.normal(0.0, turn_deg, n))), moved[:, 3:])
        faces = drops.resting_face(drops.settle_c(r["target_class"], np.concatenate([p[None], moved])).poses)
        actual = int(drops.resting_face(np.asarray(r["rest_actual_pose"])[None])[0])
        rows.append((r["target_class"], bool((faces[1:] == faces[0]).all()), int(faces[0]) == actual))
    stable = [m for _, s, m in rows if s]
    unstable = [m for _, s, m in rows if not s]
    per_class: dict[str, list[int]] = {}
    for cls, s, _ in rows:
        c = per_class.setdefault(cls, [0, 0])
        c[0] += int(s)
        c[1] += 1
    return {
        "n": len(rows),
        "stable_pct": round(100.0 * len(stable) / max(1, len(rows)), 1),
        "same_face_when_stable_pct": round(100.0 * float(np.mean(stable)), 1) if stable else None,
        "same_face_when_unstable_pct": round(100.0 * float(np.mean(unstable)), 1) if unstable else None,
        "stable_per_class": per_class,
    }


def main() -> None:
    from sim.grippers import DEFAULT_GRIPPER, GRIPPERS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--eval", required=True, help="an rb eval folder (results.jsonl, settings.json)")
    ap.add_argument("--gripper", default=DEFAULT_GRIPPER, choices=sorted(GRIPPERS))
    ap.add_argument("--method", default="reorientbot")
    ap.add_argument("--seed", type=int, default=0, help="run seed of the records rerun")
    ap.add_argument("--n", type=int, default=40, help="reoriented records rerun (the first ones)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--offline", action="store_true", help="settle the recorded poses again; rerun no task")
    ap.add_argument("--jitter", type=int, default=0, help="with --offline: also N perturbed releases per record")
    ap.add_argument("--task-world", action="store_true", help="with --offline: also settle in each task's world")
    args = ap.parse_args()
    from rb.eval_units import read_results

    folder = Path(args.eval)
    if args.offline:
        mine = [
            r
            for r in read_results(folder / "results.jsonl")
            if r["gripper"] == args.gripper and r["method"] == args.method and r["reoriented"]
        ]
        summary = {"gripper": args.gripper, "method": args.method, **offline(mine, args.workers)}
        if args.jitter:
            summary["jitter"] = jitter_stability(mine, args.jitter)
        if args.task_world:
            layout = json.loads((folder / "settings.json").read_text())["layout"]
            summary["task_world"] = offline_task_world(mine, layout, args.workers)
        print(json.dumps(summary, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(summary, indent=1))
        return
    layout = json.loads((folder / "settings.json").read_text())["layout"]
    recs = [
        r
        for r in read_results(folder / "results.jsonl")
        if r["gripper"] == args.gripper
        and r["method"] == args.method
        and r["run_seed"] == args.seed
        and r["reoriented"]
    ][: args.n]
    with spawn_pool(args.workers) as pool:
        rows = list(pool.map(one, [(r, layout) for r in recs]))
    done = [r for r in rows if r["reoriented"]]
    summary = {
        "gripper": args.gripper,
        "method": args.method,
        "rerun": len(rows),
        "reoriented_again": len(done),
        "same_face_pct": {w: round(100.0 * sum(r[w] for r in done) / max(1, len(done)), 1) for w in WORLDS},
        "none_agree": sum(not any(r[w] for w in WORLDS) for r in done),
        "rows": rows,
    }
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)


if __name__ == "__main__":
    main()
