"""Ray-cast heightmap and depth camera against known geometry."""

import mujoco
import numpy as np
import pytest

from rbcore.errors import ConfigError
from sim import raycast, scene


@pytest.fixture(scope="module")
def box_world():
    """A 10 x 6 x 4 cm static box (half sizes 0.05, 0.03, 0.02) on the table at (0.55, 0.05)."""
    spec = scene.new_world_spec()
    spec.worldbody.add_geom(
        name="box",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.05, 0.03, 0.02],
        pos=[0.55, 0.05, 0.02],
        contype=4,
        conaffinity=3,
    )
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def test_heightmap_sees_the_box_at_the_right_place(box_world):
    m, d = box_world
    c = raycast.heightmap_config()
    hm = raycast.heightmap(m, d, c)
    assert hm.shape == (128, 128) and hm.dtype == np.float32
    xs, ys = raycast.heightmap_grid(c)
    inside = (np.abs(xs[None, :] - 0.55) < 0.05 - 0.003) & (np.abs(ys[:, None] - 0.05) < 0.03 - 0.003)
    outside = (np.abs(xs[None, :] - 0.55) > 0.05 + 0.003) | (np.abs(ys[:, None] - 0.05) > 0.03 + 0.003)
    np.testing.assert_allclose(hm[inside], 0.04, atol=1e-4)
    np.testing.assert_allclose(hm[outside], 0.0, atol=1e-4)
    # Image convention: +y is up (row 0), +x is right.
    rows, cols = np.nonzero(hm > 0.02)
    assert ys[rows].mean() == pytest.approx(0.05, abs=0.004)
    assert xs[cols].mean() == pytest.approx(0.55, abs=0.004)


def test_heightmap_noise_needs_an_rng(box_world):
    m, d = box_world
    c = raycast.heightmap_config()
    c.noise_std = 0.002
    with pytest.raises(ConfigError, match="rng"):
        raycast.heightmap(m, d, c)
    a = raycast.heightmap(m, d, c, rng=np.random.default_rng(0))
    b = raycast.heightmap(m, d, c, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)


def test_depth_camera_geometry(box_world):
    m, d = box_world
    c = raycast.camera_config()
    c.position, c.target = (0.55, 0.05, 0.5), (0.55, 0.05, 0.0)
    c.up = (0.0, 1.0, 0.0)
    img = raycast.depth_camera(m, d, c)
    h, w = img.depth.shape
    # The centre pixel looks straight down at the box top (z 0.04) from 0.5 m.
    assert img.depth[h // 2, w // 2] == pytest.approx(0.46, abs=1e-3)
    np.testing.assert_allclose(img.normals[h // 2, w // 2], [0.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(img.points[h // 2, w // 2, 2], 0.04, atol=1e-3)
    # Depth back-projects to the hit points through K and the camera pose.
    from rbcore.geometry import transform_points

    v, u = 30, 200
    ray = np.array([(u - img.K[0, 2]) / img.K[0, 0], (v - img.K[1, 2]) / img.K[1, 1], 1.0]) * img.depth[v, u]
    np.testing.assert_allclose(transform_points(img.T_world_cam, ray[None])[0], img.points[v, u], atol=1e-4)


def test_depth_camera_mask_labels_instances(task_scene):
    m = task_scene.world.model
    d = task_scene.new_data()
    img = raycast.depth_camera(m, d, object_bodies=task_scene.world.object_bodies)
    seen = set(np.unique(img.instance)) - {-1}
    assert seen, "the camera must see some pile objects"
    assert seen <= set(range(task_scene.world.n_objects))
    assert img.mask(next(iter(seen))).any()
    assert np.all(img.depth[img.instance >= 0] > 0)


def test_estimated_pose_noise_has_the_requested_spread():
    from rbcore.geometry import quat_angle

    truth = np.array([0.5, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    est = np.array([raycast.estimated_pose(truth, rng, pos_std=0.004, rot_std_deg=3.0) for _ in range(4000)])
    np.testing.assert_allclose(est[:, :3].std(axis=0), 0.004, rtol=0.1)
    # The angle of a 3-D Gaussian rotation vector has RMS sqrt(3) * sigma.
    rms = np.sqrt(np.mean(quat_angle(est[:, 3:], truth[3:]) ** 2))
    assert rms == pytest.approx(np.sqrt(3) * np.deg2rad(3.0), rel=0.1)
    np.testing.assert_array_equal(raycast.estimated_pose(truth, np.random.default_rng(1), 0.0, 0.0), truth)
    with pytest.raises(ConfigError):
        raycast.estimated_pose(truth, rng, pos_std=-1.0)
