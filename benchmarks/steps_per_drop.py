"""Fewer steps per drop (issue 18): does a lower release, a shorter window test or a first-contact start cut the
sim steps a drop takes to rest without changing its resting face?

Per class, the same ``--n`` drops (:func:`sim.drops.random_drop_poses`, seed 0, 2 cm clearance) are settled by
MuJoCo C (:func:`sim.drops.settle_c`) with today's settle test and with each variant; a variant's drop agrees when
both rest on the same face (:func:`sim.drops.resting_face`) or both leave the table. A variant passes a class at
>= 98 % agreement. Lower releases keep each drop's orientation and xy and only lower it (the lowest hull vertex
``clearance`` above the table instead of 2 cm).

Usage: ``PYTHONPATH=. nice -n 19 python benchmarks/steps_per_drop.py --n 1000 --workers 2 --physics batched
--json docs/bench/FILE.json``.
"""

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

BASE_CLEARANCE = 0.02
DEG = float(np.deg2rad(1.0))

# name -> (clearance m, window s, pos_tol m, rot_tol rad, n_windows, start windows at first contact)
VARIANTS: dict[str, tuple[float, float, float, float, int, bool]] = {
    "baseline": (0.02, 0.1, 5e-4, 0.5 * DEG, 2, False),
    "release_1cm": (0.01, 0.1, 5e-4, 0.5 * DEG, 2, False),
    "release_0.5cm": (0.005, 0.1, 5e-4, 0.5 * DEG, 2, False),
    "release_0cm": (0.0, 0.1, 5e-4, 0.5 * DEG, 2, False),
    "window_0.05x2_tol_half": (0.02, 0.05, 2.5e-4, 0.25 * DEG, 2, False),
    "window_0.05x2_tol_same": (0.02, 0.05, 5e-4, 0.5 * DEG, 2, False),
    "window_0.1x1": (0.02, 0.1, 5e-4, 0.5 * DEG, 1, False),
    "first_contact": (0.02, 0.1, 5e-4, 0.5 * DEG, 2, True),
    "release_0.5cm+window_0.1x1": (0.005, 0.1, 5e-4, 0.5 * DEG, 1, False),
}


def _config(physics: str):
    from sim import drops

    return drops.batched_config() if physics == "batched" else drops.default_config()


def _poses(class_name: str, n: int, clearance: float) -> np.ndarray:
    from sim import drops

    poses = drops.random_drop_poses(class_name, n, np.random.default_rng(0), clearance=BASE_CLEARANCE)
    poses[:, 2] += clearance - BASE_CLEARANCE
    return poses


def _first_contact(class_name: str, poses: np.ndarray, params, config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drops stepped one step at a time until the object first touches the table, then the window test from there
    (the first window's reference pose is the pose at contact). Returns final poses, left-table and time to rest."""
    import mujoco

    from sim import drops
    from sim.settle import WindowSettle

    world = drops._settle_world(class_name, config)
    m = world.model
    d = mujoco.MjData(m)
    steps = max(1, round(params.window / m.opt.timestep))
    n = len(poses)
    out, left, t = np.zeros((n, 7)), np.zeros(n, bool), np.zeros(n)
    for i, pose in enumerate(poses):
        mujoco.mj_resetData(m, d)
        world.set_object_poses(d, pose[None])
        mujoco.mj_forward(m, d)
        while d.ncon == 0 and d.time < params.horizon - 1e-9:
            mujoco.mj_step(m, d)
        tracker = WindowSettle(1, params)
        tracker.update(world.object_poses(d))
        while d.time < params.horizon - 1e-9:
            mujoco.mj_step(m, d, nstep=steps)
            p = world.object_poses(d)
            if drops.off_table(p, config, True)[0]:
                left[i] = True
                break
            if tracker.update(p)[0]:
                break
        out[i], t[i] = world.object_poses(d)[0], d.time
    return out, left, t


def run_one(physics: str, class_name: str, variant: str, n: int) -> dict:
    """Settles the ``n`` drops of one class with one variant; returns poses, outcome and timing."""
    from sim import drops
    from sim.settle import SettleParams

    clearance, window, pos_tol, rot_tol, n_windows, contact = VARIANTS[variant]
    config = _config(physics)
    params = SettleParams(window=window, pos_tol=pos_tol, rot_tol=rot_tol, n_windows=n_windows)
    poses = _poses(class_name, n, clearance)
    drops.settle_c(class_name, poses[:1], params, config)  # compile the world outside the timing
    t0 = time.perf_counter()
    if contact:
        final, left, t_rest = _first_contact(class_name, poses, params, config)
    else:
        r = drops.settle_c(class_name, poses, params, config)
        final, left, t_rest = r.poses, r.left_table, r.time_to_rest
    wall = time.perf_counter() - t0
    steps = np.round(t_rest / config.timestep).astype(int)
    return {
        "physics": physics,
        "class": class_name,
        "variant": variant,
        "face": drops.resting_face(final).tolist(),
        "left": left.tolist(),
        "steps": steps.tolist(),
        "timeout": (t_rest >= SettleParams().horizon - 1e-9).tolist(),
        "wall_s": wall,
    }


def summarise(base: dict, res: dict) -> dict:
    """A variant's figures against the baseline's on the same drops."""
    fb, fv = np.array(base["face"]), np.array(res["face"])
    lb, lv = np.array(base["left"]), np.array(res["left"])
    same = (lb & lv) | (~lb & ~lv & (fb == fv))
    sb, sv = np.mean(base["steps"]), np.mean(res["steps"])
    return {
        "physics": res["physics"],
        "class": res["class"],
        "variant": res["variant"],
        "drops": len(fv),
        "same_face_pct": round(100.0 * float(same.mean()), 2),
        "passes": bool(same.mean() >= 0.98),
        "mean_steps": round(float(sv), 1),
        "steps_reduction_pct": round(100.0 * (1.0 - sv / sb), 1),
        "timeouts": int(np.sum(res["timeout"])),
        "left_table": int(lv.sum()),
        "wall_s": round(res["wall_s"], 2),
    }


def main() -> None:
    from sim import objects

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--physics", nargs="+", default=["batched"], choices=["batched", "world"])
    ap.add_argument("--classes", nargs="+", default=list(objects.TARGET_CLASSES))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    variants = ["baseline", *[v for v in args.variants if v != "baseline"]]
    jobs = [(p, c, v, args.n) for p in args.physics for c in args.classes for v in variants]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_one, *zip(*jobs, strict=True)))
    rows = []
    for p in args.physics:
        for c in args.classes:
            got = {r["variant"]: r for r in results if r["physics"] == p and r["class"] == c}
            for v in variants:
                rows.append(summarise(got["baseline"], got[v]))
                print(json.dumps(rows[-1]), flush=True)
    if args.json:
        meta = {"n": args.n, "seed": 0, "engine": "mujoco_c", "workers": args.workers, "variants": VARIANTS}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
