"""Perception stand-ins by ray casting (no OpenGL): a top-down pile heightmap and a virtual depth camera.

Rays are cast with ``mujoco.mj_multiRay`` against geom groups 0 (table, shelf, bin) and 2 (object visual
meshes): the robot, whose geoms are in group 1 (its visual meshes, :mod:`sim.panda_visual`) and groups 3-5, is
invisible to them, as the original captured the pile with the arm out of view. Noise is drawn from an explicit
``np.random.Generator``.
"""

from dataclasses import dataclass

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import ConfigError
from rbcore.geometry import axis_angle_to_quat, mat_to_quat, quat_mul, quat_normalize
from rbcore.world import HEIGHTMAP_CENTER_XY, HEIGHTMAP_RESOLUTION, HEIGHTMAP_SIZE, PILE_CENTER_XY

VISIBLE_GROUPS = np.array([1, 0, 1, 0, 0, 0], dtype=np.uint8)
# The heightmap is orthographic; rays start from one far point so one mj_multiRay call serves all pixels.
# At 1 km the horizontal error for a surface 0.3 m high at the map's corner is under 0.1 mm.
_FAR = 1000.0


def heightmap_config() -> ConfigDict:
    """The pile heightmap: the grid of :mod:`rbcore.world` (128 x 128 px at 4 mm centred on the pile)."""
    c = ConfigDict()
    c.center = HEIGHTMAP_CENTER_XY
    c.size = HEIGHTMAP_SIZE
    c.resolution = HEIGHTMAP_RESOLUTION
    c.noise_std = 0.0
    return c


def camera_config() -> ConfigDict:
    """A pinhole depth camera (RealSense-like field of view) looking at the pile from the front-top."""
    c = ConfigDict()
    c.width = 320
    c.height = 240
    c.fovy_deg = 42.5
    c.position = (0.5, -0.55, 0.8)
    c.target = (*PILE_CENTER_XY, 0.05)
    c.up = (0.0, 0.0, 1.0)
    c.depth_noise_std = 0.0
    return c


def cast(
    m: mujoco.MjModel, d: mujoco.MjData, origin: np.ndarray, dirs: np.ndarray, bodyexclude: int = -1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Casts rays from one origin (3,) along dirs (n, 3).

    Returns:
      dist: (n,) distance along each direction (in units of its length), -1 where nothing is hit.
      geomid: (n,) geom hit, -1 where none.
      normal: (n, 3) world-frame surface normal at the hit.
    """
    dirs = np.ascontiguousarray(dirs, dtype=np.float64)
    n = len(dirs)
    geomid = np.empty(n, dtype=np.int32)
    dist = np.empty(n, dtype=np.float64)
    normal = np.empty(3 * n, dtype=np.float64)
    mujoco.mj_multiRay(
        m,
        d,
        np.asarray(origin, dtype=np.float64),
        dirs.reshape(-1),
        VISIBLE_GROUPS,
        1,
        bodyexclude,
        geomid,
        dist,
        normal,
        n,
        1e9,
    )
    return dist, geomid, normal.reshape(n, 3)


def heightmap_grid(config: ConfigDict) -> tuple[np.ndarray, np.ndarray]:
    """World x (size,) of the columns and y (size,) of the rows of a heightmap.

    Image convention: row 0 is the +y edge and column 0 the -x edge, so the array shows the pile as seen from
    above with x to the right and y up.
    """
    offs = (np.arange(config.size) - (config.size - 1) / 2) * config.resolution
    return config.center[0] + offs, config.center[1] - offs


def _top_down_rays(c: ConfigDict) -> tuple[np.ndarray, np.ndarray]:
    """One far origin (3,) and the directions (size^2, 3) of the heightmap's near-orthographic rays."""
    xs, ys = heightmap_grid(c)
    gx, gy = np.meshgrid(xs, ys)
    origin = np.array([c.center[0], c.center[1], _FAR])
    return origin, np.stack([gx.ravel() - origin[0], gy.ravel() - origin[1], np.full(gx.size, -_FAR)], axis=1)


def heightmap(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    config: ConfigDict | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Top-down heightmap (size, size) float32: height of the top surface above the table (z = 0), 0 where empty.

    ``d`` must hold current kinematics (after ``mj_forward``, ``mj_kinematics`` or a step).
    """
    c = config or heightmap_config()
    if c.size < 1 or c.resolution <= 0:
        raise ConfigError(f"heightmap size and resolution must be positive, got {c.size} and {c.resolution}")
    dist, _, _ = cast(m, d, *_top_down_rays(c))
    # dist is in units of |dir|; the hit height follows from the vertical component alone.
    z = np.where(dist >= 0, _FAR - dist * _FAR, 0.0)
    hm = np.maximum(z, 0.0).reshape(c.size, c.size).astype(np.float32)
    if c.noise_std > 0:
        if rng is None:
            raise ConfigError("heightmap noise needs an rng (np.random.Generator)")
        hm = np.maximum(hm + rng.normal(0.0, c.noise_std, hm.shape).astype(np.float32), 0.0)
    return hm


def top_down_bodies(m: mujoco.MjModel, d: mujoco.MjData, config: ConfigDict | None = None) -> np.ndarray:
    """(size, size) int: body id of the top surface on the heightmap grid seen from straight above, -1 where none.

    The orthographic rays of :func:`heightmap`; ``d`` must hold current kinematics.
    """
    c = config or heightmap_config()
    _, geom, _ = cast(m, d, *_top_down_rays(c))
    body = np.where(geom >= 0, m.geom_bodyid[np.maximum(geom, 0)], -1)
    return body.reshape(c.size, c.size)


@dataclass(frozen=True)
class DepthImage:
    """What the virtual depth camera sees.

    Attributes:
      depth: (h, w) float32 z-depth in metres along the optical axis, 0 where nothing was hit.
      geom: (h, w) int32 geom id hit, -1 where none.
      instance: (h, w) int32 object instance index (see :class:`sim.scene.World`), -1 for scene or nothing.
      normals: (h, w, 3) float32 world-frame surface normals (zero where nothing was hit).
      points: (h, w, 3) float32 world-frame hit points (zero where nothing was hit).
      T_world_cam: (7,) camera pose; camera frame x right, y down, z forward (OpenCV).
      K: (3, 3) intrinsics.
    """

    depth: np.ndarray
    geom: np.ndarray
    instance: np.ndarray
    normals: np.ndarray
    points: np.ndarray
    T_world_cam: np.ndarray
    K: np.ndarray

    def mask(self, instance: int) -> np.ndarray:
        """(h, w) bool mask of one object instance."""
        return self.instance == instance


def look_at(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation matrix (3, 3) of an OpenCV camera at ``position`` looking at ``target`` (columns: x, y, z axes)."""
    z = np.asarray(target, float) - np.asarray(position, float)
    if np.linalg.norm(z) < 1e-9:
        raise ConfigError("camera position and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def intrinsics(width: int, height: int, fovy_deg: float) -> np.ndarray:
    """Pinhole intrinsics (3, 3) with square pixels and the principal point at the centre."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def depth_camera(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    config: ConfigDict | None = None,
    object_bodies: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> DepthImage:
    """Renders depth, per-object masks and normals by casting one ray per pixel.

    Args:
      m, d: The world (kinematics up to date).
      config: Camera pose and intrinsics (:func:`camera_config`).
      object_bodies: Body id per object instance, to label the mask (``World.object_bodies``).
      rng: Needed when ``config.depth_noise_std > 0``.
    """
    c = config or camera_config()
    if c.width < 1 or c.height < 1 or not 0 < c.fovy_deg < 180:
        raise ConfigError(f"bad camera size/fov: {c.width}x{c.height}, fovy {c.fovy_deg}")
    R = look_at(c.position, c.target, c.up)
    K = intrinsics(c.width, c.height, c.fovy_deg)
    u, v = np.meshgrid(np.arange(c.width), np.arange(c.height))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], axis=-1)
    dirs = rays_cam.reshape(-1, 3) @ R.T  # z component in the camera frame is 1, so dist is z-depth
    origin = np.asarray(c.position, float)
    dist, geom, normal = cast(m, d, origin, dirs)
    hit = dist >= 0
    depth = np.where(hit, dist, 0.0)
    if c.depth_noise_std > 0:
        if rng is None:
            raise ConfigError("depth noise needs an rng (np.random.Generator)")
        depth = np.where(hit, depth + rng.normal(0.0, c.depth_noise_std, depth.shape), 0.0)
    points = np.where(hit[:, None], origin + dirs * depth[:, None], 0.0)
    instance = np.full(geom.shape, -1, dtype=np.int32)
    if object_bodies is not None and len(object_bodies):
        body = np.where(geom >= 0, m.geom_bodyid[np.maximum(geom, 0)], -1)
        lookup = {int(b): i for i, b in enumerate(object_bodies)}
        instance = np.array([lookup.get(int(b), -1) for b in body], dtype=np.int32)
    shape = (c.height, c.width)

    return DepthImage(
        depth=depth.reshape(shape).astype(np.float32),
        geom=geom.reshape(shape),
        instance=instance.reshape(shape),
        normals=np.where(hit[:, None], normal, 0.0).reshape(*shape, 3).astype(np.float32),
        points=points.reshape(*shape, 3).astype(np.float32),
        T_world_cam=np.concatenate([origin, mat_to_quat(R)]),
        K=K,
    )


def estimated_pose(
    T_world_obj: np.ndarray, rng: np.random.Generator, pos_std: float = 0.005, rot_std_deg: float = 2.0
) -> np.ndarray:
    """A pose estimate (7,) of an object: the true pose with Gaussian noise, standing in for pose estimation.

    Args:
      T_world_obj: (7,) true pose.
      rng: Source of the noise.
      pos_std: Standard deviation (m) of the position error along each axis.
      rot_std_deg: Standard deviation (deg) of the rotation error about each axis (a small rotation vector,
        applied in the world frame).
    """
    if pos_std < 0 or rot_std_deg < 0:
        raise ConfigError(f"pose noise must be >= 0, got pos_std={pos_std}, rot_std_deg={rot_std_deg}")
    T = np.asarray(T_world_obj, dtype=float)
    rotvec = rng.normal(0.0, np.deg2rad(rot_std_deg), 3)
    angle = float(np.linalg.norm(rotvec))
    dq = axis_angle_to_quat(rotvec, angle) if angle > 0 else np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([T[:3] + rng.normal(0.0, pos_std, 3), quat_normalize(quat_mul(dq, T[3:]))])
