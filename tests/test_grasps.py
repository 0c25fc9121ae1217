"""Tests of plan.grasps: axes anti-parallel to normals, grasps on the target's mask, goal grasps on the opening side."""

import numpy as np
import pytest

from plan import grasps
from rb.pipeline import default_config, goal_grasps
from rbcore.geometry import pose_mul, rotate, transform_points
from sim import shelf


@pytest.fixture(scope="module")
def config():
    return default_config().grasps


@pytest.fixture(scope="module")
def pick(task_scene, config):
    ts = task_scene
    d = ts.new_data()
    T = ts.world.object_poses(d)[ts.target]
    g, image = grasps.sample_grasps(
        ts.world.model,
        d,
        ts.world.object_bodies,
        ts.target,
        grasps.pick_camera(T, config),
        np.random.default_rng(0),
        config,
    )
    return g, image, T


def _z_axes(T_obj_tcp: np.ndarray) -> np.ndarray:
    return rotate(T_obj_tcp[:, 3:], np.broadcast_to([0.0, 0.0, 1.0], (len(T_obj_tcp), 3)))


def test_pick_grasps_on_mask_and_antiparallel(pick, task_scene, config):
    g, image, T = pick
    assert 0 < len(g) <= config.n_grasps
    assert np.allclose(np.linalg.norm(g.normals, axis=1), 1.0)
    assert np.allclose(_z_axes(g.T_obj_tcp), -g.normals, atol=1e-9)
    assert np.allclose(g.T_obj_tcp[:, :3], g.points)
    rows, cols = g.pixels[:, 0], g.pixels[:, 1]
    # On the target's mask, and the points are the image's points mapped into the object frame.
    assert np.all(image.mask(task_scene.target)[rows, cols])
    assert np.allclose(transform_points(T, g.points), image.points[rows, cols], atol=1e-5)
    # The normals face the camera and agree with the ray-cast surface normals.
    n_world = rotate(np.broadcast_to(T[3:], (len(g), 4)), g.normals)
    view = image.T_world_cam[:3] - image.points[rows, cols]
    assert np.all(np.sum(n_world * view, axis=1) > 0)
    assert np.median(np.sum(n_world * image.normals[rows, cols], axis=1)) > 0.95


def test_edges_are_excluded(pick, task_scene, config):
    _, image, _ = pick
    ok = grasps.candidate_mask(image, task_scene.target, config)
    mask = image.mask(task_scene.target)
    assert ok.sum() > 0 and np.all(mask[ok])
    border = mask & ~np.roll(mask, 1, axis=0) | mask & ~np.roll(mask, -1, axis=1)
    assert not np.any(ok & border)


def test_goal_grasps_face_the_opening(task_scene, config):
    ts = task_scene
    d = ts.new_data()
    g = goal_grasps(ts, d, np.random.default_rng(1), config)
    assert len(g) == config.n_grasps
    goal = ts.goal.goal_pose
    n_world = rotate(np.broadcast_to(goal[3:], (len(g), 4)), g.normals)
    cos = n_world @ shelf.OPENING_DIRECTION
    assert np.all(cos >= np.cos(np.deg2rad(config.max_view_angle_deg)) - 1e-6)
    # The grasp points lie on the object's opening side (towards -y of its centre).
    p_world = transform_points(goal, g.points)
    assert np.all(p_world[:, 1] < goal[1] + 0.01)
    # Mapped to another pose of the object, the grasp follows it.
    other = np.array([0.5, -0.4, 0.1, *ts.goal.goal_pose[3:]])
    T_tcp = pose_mul(other, g.T_obj_tcp[0])
    assert np.allclose(T_tcp[:3], transform_points(other, g.points[:1])[0])


def test_seeded(task_scene, config):
    ts = task_scene
    d = ts.new_data()
    a = goal_grasps(ts, d, np.random.default_rng(5), config)
    b = goal_grasps(ts, d, np.random.default_rng(5), config)
    c = goal_grasps(ts, d, np.random.default_rng(6), config)
    assert np.array_equal(a.T_obj_tcp, b.T_obj_tcp) and not np.array_equal(a.T_obj_tcp, c.T_obj_tcp)
