"""Pose geometry: round trips and composition identities."""

import numpy as np

from rbcore import geometry as g


def test_pose_mat_round_trip_and_inverse():
    rng = np.random.default_rng(0)
    q = g.random_quat(rng, 50)
    p = np.concatenate([rng.normal(size=(50, 3)), q], axis=1)
    np.testing.assert_allclose(g.mat_to_pose(g.pose_to_mat(p)), p, atol=1e-12)
    ident = g.pose_mul(p, g.pose_inv(p))
    np.testing.assert_allclose(ident, np.tile(g.IDENTITY_POSE, (50, 1)), atol=1e-12)


def test_rotate_matches_matrix_and_euler_order():
    rng = np.random.default_rng(1)
    q = g.random_quat(rng, 20)
    v = rng.normal(size=(20, 3))
    np.testing.assert_allclose(g.rotate(q, v), np.einsum("nij,nj->ni", g.quat_to_mat(q), v), atol=1e-12)
    a = np.array([0.3, -0.2, 1.1])
    Rx = g.quat_to_mat(g.axis_angle_to_quat(np.array([1.0, 0, 0]), a[0]))
    Ry = g.quat_to_mat(g.axis_angle_to_quat(np.array([0, 1.0, 0]), a[1]))
    Rz = g.quat_to_mat(g.axis_angle_to_quat(np.array([0, 0, 1.0]), a[2]))
    np.testing.assert_allclose(g.quat_to_mat(g.euler_xyz_to_quat(a)), Rz @ Ry @ Rx, atol=1e-12)


def test_random_quat_is_uniform_enough():
    q = g.random_quat(np.random.default_rng(2), 20000)
    z = g.rotate(q, np.tile([0.0, 0.0, 1.0], (20000, 1)))
    # A uniform rotation sends z to a uniform direction: each coordinate has mean 0 and variance 1/3.
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=0.02)
    np.testing.assert_allclose(z.var(axis=0), 1 / 3, atol=0.02)


def test_two_vector_quaternion_including_antiparallel():
    for a, b in [([0, 0, 1], [1, 0, 0]), ([0, 0, 1], [0, 0, -1]), ([1, 2, 3], [-3, 1, 0.5])]:
        q = g.quat_from_two_vectors(np.array(a, float), np.array(b, float))
        out = g.rotate(q, np.array(a, float) / np.linalg.norm(a))
        np.testing.assert_allclose(out, np.array(b) / np.linalg.norm(b), atol=1e-9)


def test_single_vector_fast_paths_match_batched():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q, r, v = g.random_quat(rng), g.random_quat(rng), rng.normal(size=3)
        np.testing.assert_allclose(g.rotate(q, v), g.rotate(q[None], v[None])[0], atol=1e-12)
        np.testing.assert_allclose(g.quat_mul(q, r), g.quat_mul(q[None], r[None])[0], atol=1e-12)
        np.testing.assert_allclose(g.quat_normalize(-3.0 * q), g.quat_normalize(-3.0 * q[None])[0], atol=1e-12)
        assert g.quat_normalize(-q)[0] >= 0
