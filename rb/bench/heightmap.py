"""Ray-cast observation times: the heightmap and depth camera each task and each label's scene start from."""

import statistics
import time


def bench_heightmap(n: int) -> dict:
    """Ray-cast heightmap (128 x 128) and depth camera (320 x 240) times on the default task scene."""
    from sim import raycast, task
    from sim.grippers import DEFAULT_GRIPPER

    ts = task.build_task_scene(task.Task(1000, "front"), DEFAULT_GRIPPER)
    m = ts.world.model
    d = ts.new_data()
    times_h, times_d = [], []
    for _ in range(max(1, n)):
        t = time.perf_counter()
        raycast.heightmap(m, d)
        times_h.append(time.perf_counter() - t)
        t = time.perf_counter()
        raycast.depth_camera(m, d, object_bodies=ts.world.object_bodies)
        times_d.append(time.perf_counter() - t)
    return {
        "heightmap_128x128_ms_median": round(1e3 * statistics.median(times_h), 2),
        "depth_320x240_ms_median": round(1e3 * statistics.median(times_d), 2),
        "repetitions": len(times_h),
    }
