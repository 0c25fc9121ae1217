"""Rigid-body geometry in numpy, shared by every package (``plan/`` included, so no JAX here).

Conventions (see :mod:`rbcore`): ``pose: (7,) [x, y, z, qw, qx, qy, qz]``; quaternions are unit, (w, x, y, z);
``T_a_b`` is the pose (or (4, 4) matrix) of frame ``b`` expressed in frame ``a``. Functions accept a leading
batch dimension where noted.
"""

import math

import numpy as np

IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Normalises quaternions q: (..., 4) and picks the w >= 0 hemisphere."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:  # single quaternion: Python floats beat numpy's per-call overhead (planning calls this a lot)
        w, x, y, z = q.tolist()
        n = math.sqrt(w * w + x * x + y * y + z * z)
        n = -n if w < 0 else n
        return np.array([w / n, x / n, y / n, z / n])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (..., 4)."""
    if np.ndim(a) == 1 and np.ndim(b) == 1:
        aw, ax, ay, az = np.asarray(a, dtype=float).tolist()
        bw, bx, by, bz = np.asarray(b, dtype=float).tolist()
        return np.array(
            [
                aw * bw - ax * bx - ay * by - az * bz,
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
            ]
        )
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), (..., 4)."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4), w >= 0, from rotation matrices R: (..., 3, 3) (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    out = np.empty((R.shape[0], 4))
    for i, m in enumerate(R):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return quat_normalize(out).reshape(*batch, 4)


def axis_angle_to_quat(axis: np.ndarray, angle: float | np.ndarray) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` (rad) about ``axis`` (3,) (need not be unit)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def euler_xyz_to_quat(angles: np.ndarray) -> np.ndarray:
    """Quaternions from static-frame X-Y-Z Euler angles (..., 3): R = Rz(c) @ Ry(b) @ Rx(a)."""
    angles = np.asarray(angles, dtype=float)
    qx = axis_angle_to_quat(np.array([1.0, 0, 0]), angles[..., 0])
    qy = axis_angle_to_quat(np.array([0, 1.0, 0]), angles[..., 1])
    qz = axis_angle_to_quat(np.array([0, 0, 1.0]), angles[..., 2])
    return quat_normalize(quat_mul(qz, quat_mul(qy, qx)))


def random_quat(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Uniform random rotations on SO(3) (Shoemake), shape (4,) or (n, 4)."""
    u1, u2, u3 = rng.random((3,) if n is None else (3, n))
    q = np.stack(
        [
            np.sqrt(u1) * np.cos(2 * np.pi * u3),
            np.sqrt(1 - u1) * np.sin(2 * np.pi * u2),
            np.sqrt(1 - u1) * np.cos(2 * np.pi * u2),
            np.sqrt(u1) * np.sin(2 * np.pi * u3),
        ],
        axis=-1,
    )
    return quat_normalize(q)


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions a and b, (...,)."""
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def pose_to_mat(pose: np.ndarray) -> np.ndarray:
    """(..., 4, 4) homogeneous matrices from poses (..., 7)."""
    pose = np.asarray(pose, dtype=float)
    T = np.zeros((*pose.shape[:-1], 4, 4))
    T[..., :3, :3] = quat_to_mat(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def mat_to_pose(T: np.ndarray) -> np.ndarray:
    """Poses (..., 7) from homogeneous matrices (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], mat_to_quat(T[..., :3, :3])], axis=-1)


def pose_mul(T_a_b: np.ndarray, T_b_c: np.ndarray) -> np.ndarray:
    """Composes poses: T_a_c = T_a_b * T_b_c, (..., 7)."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    T_b_c = np.asarray(T_b_c, dtype=float)
    p = T_a_b[..., :3] + rotate(T_a_b[..., 3:], T_b_c[..., :3])
    return np.concatenate([p, quat_normalize(quat_mul(T_a_b[..., 3:], T_b_c[..., 3:]))], axis=-1)


def pose_inv(T_a_b: np.ndarray) -> np.ndarray:
    """Inverse pose T_b_a, (..., 7)."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    qi = quat_conj(T_a_b[..., 3:])
    return np.concatenate([-rotate(qi, T_a_b[..., :3]), qi], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotates vectors v: (..., 3) by unit quaternions q: (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    if q.ndim == 1 and v.ndim == 1:  # v + 2w (u x v) + 2 u x (u x v) on Python floats
        w, x, y, z = q.tolist()
        vx, vy, vz = v.tolist()
        tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
        return np.array(
            [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)]
        )
    u = q[..., 1:]
    w = q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Maps points (n, 3) given in frame b into frame a with the pose T_a_b (7,)."""
    T = np.asarray(T_a_b, dtype=float)
    return np.asarray(points_b, dtype=float) @ quat_to_mat(T[3:]).T + T[:3]


def quat_from_two_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc unit quaternion rotating direction a (3,) onto direction b (3,)."""
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    b = np.asarray(b, dtype=float) / np.linalg.norm(b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-9:
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return axis_angle_to_quat(perp, np.pi)
    q = np.concatenate([[1.0 + c], np.cross(a, b)])
    return quat_normalize(q)
