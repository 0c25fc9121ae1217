"""Pictures and text summaries of a task scene (used by ``rb demo`` and ``rb show``)."""

from pathlib import Path

import numpy as np

from rbcore.errors import RenderError
from sim import raycast, render
from sim.task import TaskScene


def summary(ts: TaskScene) -> str:
    """A human-readable summary: the pile's objects, the target and the goal."""
    lines = [f"task {ts.task} with gripper {ts.gripper.name}: pile seed {ts.pile.seed}, {len(ts.pile.classes)} objects"]
    if ts.pile.discarded:
        lines.append(f"  ({len(ts.pile.discarded)} left the table and were discarded: {', '.join(ts.pile.discarded)})")
    for i, (c, p) in enumerate(zip(ts.pile.classes, ts.pile.poses, strict=True)):
        mark = "  <- target" if i == ts.target else ""
        lines.append(f"  [{i}] {c:<20} xyz ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}){mark}")
    g = ts.goal.goal_pose
    lines.append(
        f"goal: {ts.target_class} with its {ts.goal.face} face out of the shelf opening, at xyz "
        f"({g[0]:+.3f}, {g[1]:+.3f}, {g[2]:+.3f}) quat ({g[3]:+.3f}, {g[4]:+.3f}, {g[5]:+.3f}, {g[6]:+.3f}); "
        f"{len(ts.goal.row_poses)} {ts.target_class} already on the shelf"
    )
    return "\n".join(lines)


def write_task_pictures(
    ts: TaskScene, out: Path, with_render: bool = True, views: list[str] | None = None
) -> tuple[list[Path], list[str]]:
    """Writes scene renders (if an OpenGL backend exists), the heightmap and the target's depth and mask.

    Returns:
      The files written, and messages about what could not be made (e.g. no OpenGL backend).
    """
    out = Path(out)
    m = ts.world.model
    d = ts.new_data()
    hm = raycast.heightmap(m, d)
    di = raycast.depth_camera(m, d, object_bodies=ts.world.object_bodies)
    target_depth = np.where(di.instance == ts.target, di.depth, np.nan)
    written = [
        render.save_png(render.colormap(hm, vmin=0.0), out / "heightmap.png", scale=3),
        render.save_png(render.colormap(np.where(di.depth > 0, di.depth, np.nan)), out / "depth.png"),
        render.save_png(render.mask_image(di.instance, highlight=ts.target), out / "mask.png"),
        render.save_png(render.colormap(target_depth), out / "target_depth.png"),
    ]
    np.savez_compressed(
        out / "perception.npz",
        heightmap=hm,
        depth=di.depth,
        instance=di.instance,
        normals=di.normals,
        K=di.K,
        T_world_cam=di.T_world_cam,
    )
    written.append(out / "perception.npz")
    problems: list[str] = []
    if with_render:
        for view in views or list(render.VIEWS):
            try:
                written.append(render.save_png(render.render_scene(m, d, view), out / f"scene_{view}.png"))
            except RenderError as e:
                problems.append(str(e))
                break
    return written, problems
