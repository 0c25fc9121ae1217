"""The heuristic reorientation baseline (the paper's Sec. V): upright object, yawed so the goal grasp faces the robot.

Candidate xy positions form a grid over the reorientation area beside the pile; a position is kept if a square
of side = the object's longest extent around it is free of the pile in the heightmap (cells inside the map
below ``free_height``; cells outside it count as free). The orientation is the class's canonical upright
orientation turned about world z so that the goal grasp's surface normal points to -x (towards the robot base);
the height puts the object's lowest point ``clearance`` above the table.
"""

from __future__ import annotations

import numpy as np
from ml_collections import ConfigDict

from rbcore.geometry import axis_angle_to_quat, quat_mul, quat_normalize, rotate
from sim import raycast

Z_AXIS = np.array([0.0, 0.0, 1.0])


def default_config() -> ConfigDict:
    """The reorientation area (the original's) and the free-space test."""
    c = ConfigDict()
    c.x_range = (0.25, 0.75)
    c.y_range = (-0.55, -0.25)
    c.nx = 10
    c.ny = 8
    c.free_height = 0.01  # m
    c.clearance = 0.02  # m above the table
    c.preferred_xy = (0.45, -0.40)  # free positions are tried nearest first
    return c


def free_positions(
    heightmap: np.ndarray,
    longest_extent: float,
    config: ConfigDict | None = None,
    heightmap_config: ConfigDict | None = None,
) -> np.ndarray:
    """Grid positions (n, 2) of the reorientation area free of the pile, nearest to ``preferred_xy`` first."""
    c = config or default_config()
    hc = heightmap_config or raycast.heightmap_config()
    xs_map, ys_map = raycast.heightmap_grid(hc)
    (x0, x1), (y0, y1) = c.x_range, c.y_range
    gx, gy = np.meshgrid(np.linspace(float(x0), float(x1), c.nx), np.linspace(float(y0), float(y1), c.ny))
    half = 0.5 * longest_extent
    keep = []
    for x, y in zip(gx.ravel(), gy.ravel(), strict=True):
        cols = np.flatnonzero(np.abs(xs_map - x) <= half)
        rows = np.flatnonzero(np.abs(ys_map - y) <= half)
        if cols.size and rows.size and np.max(heightmap[np.ix_(rows, cols)]) >= c.free_height:
            continue
        keep.append((x, y))
    pts = np.array(keep).reshape(-1, 2)
    order = np.argsort(np.linalg.norm(pts - np.asarray(c.preferred_xy), axis=1), kind="stable")
    return pts[order]


def heuristic_orientation(upright_quat: np.ndarray, normal_obj: np.ndarray) -> np.ndarray:
    """Quaternion (4,): upright, turned about z so that the object-frame normal (3,) points to -x.

    A normal that is (nearly) vertical when upright leaves the yaw free; the upright orientation is returned.
    """
    up = np.asarray(upright_quat, dtype=float)
    n = rotate(up, np.asarray(normal_obj, dtype=float))
    if np.hypot(n[0], n[1]) < 1e-3:
        return quat_normalize(up)
    yaw = np.pi - np.arctan2(n[1], n[0])
    return quat_normalize(quat_mul(axis_angle_to_quat(Z_AXIS, yaw), up))


def pose_on_table(quat: np.ndarray, xy: np.ndarray, points_obj: np.ndarray, clearance: float) -> np.ndarray:
    """Pose (7,) at ``xy`` (2,) with orientation ``quat`` whose lowest point (of points_obj (n, 3)) is clearance up."""
    z = clearance - float(np.min(rotate(np.broadcast_to(quat, (len(points_obj), 4)), points_obj)[:, 2]))
    return np.array([xy[0], xy[1], z, *quat])
