"""Suction grasp sampling on the visible surface of an object, from a virtual depth camera (the paper's Sec. III).

The object is "rendered" (ray cast, :func:`sim.raycast.depth_camera`) in a world where it stands at the pose of
interest: its pile pose for the first pick, or its goal pose on the shelf, seen from the pre-place pose through
the opening, so that faces hidden by the shelf, the row or the object itself yield no grasp. From the depth
image's point cloud, surface normals are estimated by central differences over ``normal_px`` pixels. A pixel is
a grasp candidate if it lies on the object's mask at least ``edge_px`` pixels away from the mask border, has no
depth discontinuity larger than ``max_depth_jump`` within that neighbourhood, and its normal is within
``max_view_angle`` of the viewing direction (no grazing surfaces). About ``n_grasps`` candidates are drawn
without replacement with the caller's ``np.random.Generator``.

A grasp is a TCP pose whose z axis (the suction axis) is the negated surface normal, at the surface point; its
rotation about z is free (the shortest-arc rotation from the object's z is stored). Grasps are kept in the
object frame (``T_obj_tcp``), so a grasp sampled at the goal pose maps to any other pose of the object.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.geometry import pose_inv, quat_from_two_vectors, rotate, transform_points
from sim import raycast

Z_AXIS = np.array([0.0, 0.0, 1.0])


def default_config() -> ConfigDict:
    """Sampling parameters."""
    c = ConfigDict()
    c.n_grasps = 30
    c.edge_px = 3  # pixels kept away from the mask border
    c.normal_px = 2  # half-width of the normal-estimation stencil
    c.max_depth_jump = 0.01  # m, largest depth change within the edge neighbourhood
    c.max_view_angle_deg = 60.0  # normals more oblique than this to the viewing ray are grazing
    c.pick_camera_offset = (-0.15, -0.2, 0.55)  # m, camera above the object for the pick grasps
    c.goal_camera_distance = 0.35  # m, camera out of the shelf opening for the goal grasps
    c.width = 320
    c.height = 240
    return c


class GraspSet(NamedTuple):
    """Suction grasps in the object frame.

    Attributes:
      points: (n, 3) grasp points on the surface.
      normals: (n, 3) outward unit surface normals.
      T_obj_tcp: (n, 7) TCP poses: z axis = -normal, origin at the point (rotation about z is free).
      pixels: (n, 2) (row, column) of each grasp in the image it was sampled from.
    """

    points: np.ndarray
    normals: np.ndarray
    T_obj_tcp: np.ndarray
    pixels: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _shift(a: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    """a shifted so that out[r, c] = a[r + dr, c + dc] (``fill`` outside)."""
    out = np.full_like(a, fill)
    h, w = a.shape[:2]
    r0, r1 = max(0, -dr), min(h, h - dr)
    c0, c1 = max(0, -dc), min(w, w - dc)
    out[r0:r1, c0:c1] = a[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
    return out


def point_cloud_normals(points: np.ndarray, k: int, toward: np.ndarray) -> np.ndarray:
    """Normals (h, w, 3) of an organised point cloud (h, w, 3) by central differences over k pixels.

    Oriented towards the camera position ``toward`` (3,); zero where the stencil leaves the image.
    """
    dx = _shift(points, 0, k, 0.0) - _shift(points, 0, -k, 0.0)
    dy = _shift(points, k, 0, 0.0) - _shift(points, -k, 0, 0.0)
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    flip = np.sum(n * (toward - points), axis=-1, keepdims=True) < 0
    return np.where(flip, -n, n)


def candidate_mask(image: raycast.DepthImage, instance: int, config: ConfigDict | None = None) -> np.ndarray:
    """(h, w) bool: pixels of ``instance`` far from mask borders and depth edges, with non-grazing normals."""
    c = config or default_config()
    mask = image.instance == instance
    depth = image.depth.astype(float)
    ok = mask.copy()
    e = int(c.edge_px)
    for dr in range(-e, e + 1):
        for dc in range(-e, e + 1):
            if dr == 0 and dc == 0:
                continue
            ok &= _shift(mask, dr, dc, False)
            ok &= np.abs(_shift(depth, dr, dc, 0.0) - depth) <= c.max_depth_jump
    cam = image.T_world_cam[:3]
    normals = point_cloud_normals(image.points.astype(float), int(c.normal_px), cam)
    view = cam - image.points.astype(float)
    view /= np.maximum(np.linalg.norm(view, axis=-1, keepdims=True), 1e-12)
    cos = np.sum(normals * view, axis=-1)
    ok &= cos >= np.cos(np.deg2rad(c.max_view_angle_deg))
    return ok


def grasps_from_image(
    image: raycast.DepthImage,
    instance: int,
    T_world_obj: np.ndarray,
    rng: np.random.Generator,
    config: ConfigDict | None = None,
) -> GraspSet:
    """Samples grasps on one object instance of a depth image.

    Args:
      image: A depth image holding the object (instance map, world points).
      instance: The object's instance index in ``image.instance``.
      T_world_obj: (7,) the object's pose when the image was taken.
      rng: Draws the grasp pixels.
      config: :func:`default_config` if None.

    Returns:
      Up to ``config.n_grasps`` grasps in the object frame (fewer if fewer pixels qualify; possibly none).
    """
    c = config or default_config()
    ok = candidate_mask(image, instance, c)
    rows, cols = np.nonzero(ok)
    n = min(int(c.n_grasps), len(rows))
    if n == 0:
        empty = np.zeros((0, 3))
        return GraspSet(empty, empty, np.zeros((0, 7)), np.zeros((0, 2), dtype=int))
    pick = rng.choice(len(rows), size=n, replace=False)
    r, col = rows[pick], cols[pick]
    cam = image.T_world_cam[:3]
    normals_w = point_cloud_normals(image.points.astype(float), int(c.normal_px), cam)[r, col]
    points_w = image.points.astype(float)[r, col]
    T_obj_world = pose_inv(np.asarray(T_world_obj, dtype=float))
    points_o = transform_points(T_obj_world, points_w)
    normals_o = rotate(np.broadcast_to(T_obj_world[3:], (n, 4)), normals_w)
    T_obj_tcp = np.array([[*p, *quat_from_two_vectors(Z_AXIS, -nv)] for p, nv in zip(points_o, normals_o, strict=True)])
    return GraspSet(points_o, normals_o, T_obj_tcp, np.stack([r, col], axis=1))


def _camera(position: np.ndarray, target: np.ndarray, c: ConfigDict) -> ConfigDict:
    cam = raycast.camera_config()
    cam.width, cam.height = int(c.width), int(c.height)
    cam.position = tuple(float(x) for x in position)
    cam.target = tuple(float(x) for x in target)
    return cam


def pick_camera(T_world_obj: np.ndarray, config: ConfigDict | None = None) -> ConfigDict:
    """Camera config looking down at an object from above and in front (the robot's side)."""
    c = config or default_config()
    p = np.asarray(T_world_obj[:3], dtype=float)
    return _camera(p + np.asarray(c.pick_camera_offset, dtype=float), p, c)


def goal_camera(T_world_goal: np.ndarray, opening: np.ndarray, config: ConfigDict | None = None) -> ConfigDict:
    """Camera config out of the shelf opening (direction ``opening`` (3,)), looking horizontally at the goal."""
    c = config or default_config()
    p = np.asarray(T_world_goal[:3], dtype=float)
    o = np.asarray(opening, dtype=float) / np.linalg.norm(opening)
    return _camera(p + c.goal_camera_distance * o, p, c)


def sample_grasps(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    object_bodies: np.ndarray,
    instance: int,
    camera: ConfigDict,
    rng: np.random.Generator,
    config: ConfigDict | None = None,
) -> tuple[GraspSet, raycast.DepthImage]:
    """Renders the world (kinematics up to date) with ``camera`` and samples grasps on ``instance``.

    The object's pose is read from ``d`` (``xpos``/``xquat`` of its body).

    Returns:
      The grasps (object frame) and the image they came from.
    """
    image = raycast.depth_camera(m, d, camera, object_bodies=object_bodies)
    body = int(object_bodies[instance])
    T_world_obj = np.concatenate([d.xpos[body], d.xquat[body]])
    return grasps_from_image(image, instance, T_world_obj, rng, config), image
