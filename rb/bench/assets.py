"""Asset build time: how long ``rb assets build`` takes to rebuild the YCB classes from their meshes."""

import sys
import tempfile
import time
from pathlib import Path


def bench_assets() -> dict:
    """Rebuilds every YCB class into a temporary folder; seconds per class and in all.

    Progress: a tqdm bar over the classes on stderr, with the latest line of the build log of the class under way.
    """
    from tqdm import tqdm

    from sim import assets_build, objects

    reports = []
    names = list(objects.YCB_CLASSES)
    with tempfile.TemporaryDirectory() as tmp, tqdm(names, desc="assets", unit="class", file=sys.stderr) as bar:
        t = time.perf_counter()
        for name in bar:
            bar.set_postfix_str(f"[{name}] building")
            reports += assets_build.build_ycb([name], Path(tmp), log=bar.set_postfix_str)
        total = time.perf_counter() - t
    return {
        "total_s": round(total, 1),
        "per_class": {
            r.name: {"s": round(r.seconds, 1), "hulls": r.n_hulls, "max_vertices": r.max_hull_vertices} for r in reports
        },
    }
