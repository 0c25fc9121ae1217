"""Samples/s of ``rb generate pickable`` against workers, the process pool against a local Ray cluster (issue 19).

Each run makes the same dataset (``--units`` pickable units of one target each: piles 0 .. units-1, 8 candidates
and 2 grasps per unit) into a fresh folder, on ``local`` with 1 and 2 workers and on a Ray cluster of this machine
started with 1 and 2 CPUs; it checks that every run's files equal the first's, byte for byte. The wall time of a run
includes its workers' start (pool processes spawned, Ray workers started lazily), not the Ray cluster's start, which
is reported apart. Overhead per unit: (Ray's seconds - the pool's) / units at the same worker count.

Usage: ``python benchmarks/ray_scaling.py [--units 12] [--workers 1 2] [--json out.json]``
"""

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import ray

from rb import datagen, executors


def _config(units: int):
    c = datagen.default_pickable_config()
    c.train_seeds, c.val_seeds, c.test_seeds = (0, units), (units, units), (units, units)
    c.targets_per_pile, c.candidates_per_unit, c.grasps_per_candidate, c.shard_size = 1, 8, 2, 64
    return c


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.np*"))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=12)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    c = _config(args.units)
    rows, reference = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.workers:
            for name in ("local", "ray"):
                t0 = time.perf_counter()
                if name == "ray":
                    ray.init(num_cpus=n, log_to_driver=False)
                started = time.perf_counter() - t0
                ex = executors.LocalExecutor(n) if name == "local" else executors.RayExecutor()
                out = Path(tmp) / f"{name}{n}"
                s = datagen.generate(out, "pickable", c, executor=ex, progress=False)
                files = _files(out)
                reference = reference or files
                rows.append(
                    {
                        "executor": name,
                        "workers": n,
                        "units": s["generated"],
                        "samples": s["generated_samples"],
                        "seconds": s["seconds"],
                        "samples_per_s": s["samples_per_s"],
                        "cluster_start_s": round(started, 2) if name == "ray" else None,
                        "same_bytes_as_first": files == reference,
                    }
                )
                print(json.dumps(rows[-1]), flush=True)
                if name == "ray":
                    ray.shutdown()
    by = {(r["executor"], r["workers"]): r for r in rows}
    for r in rows:
        if r["executor"] == "ray":
            base = by[("local", r["workers"])]
            r["overhead_s_per_unit"] = round((r["seconds"] - base["seconds"]) / r["units"], 3)
            r["overhead_pct"] = round(100 * (r["seconds"] / base["seconds"] - 1), 1)
    result = {
        "benchmark": "ray_scaling",
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_before": os.getloadavg()[0],
        "rows": rows,
    }
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
