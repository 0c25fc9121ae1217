"""Asset build time: how long ``rb assets build`` takes to rebuild the YCB classes from their meshes."""

import tempfile
import time
from pathlib import Path


def bench_assets() -> dict:
    """Rebuilds every YCB class into a temporary folder; seconds per class and in all."""
    from sim import assets_build

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        reports = assets_build.build_ycb(None, Path(tmp), log=lambda _: None)
        total = time.perf_counter() - t
    return {
        "total_s": round(total, 1),
        "per_class": {
            r.name: {"s": round(r.seconds, 1), "hulls": r.n_hulls, "max_vertices": r.max_hull_vertices} for r in reports
        },
    }
