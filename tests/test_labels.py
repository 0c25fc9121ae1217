"""The pickable label: reachable goal grasps through pre-grasp and approach, blocked by table and pile."""

import numpy as np
import pytest

from plan.labels import PickableLabeller
from rbcore.geometry import pose_mul, quat_from_two_vectors
from sim import objects, raycast
from sim.grippers import gripper
from sim.robot import HOME_Q

CLASS = "003_cracker_box"
DOWN = quat_from_two_vectors(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))


@pytest.fixture(scope="module")
def box():
    o = objects.load(CLASS)
    top = np.array([0.0, 0.0, o.aabb_max[2], *DOWN])  # on the top face, suction axis down into it
    bottom = np.array([0.0, 0.0, o.aabb_min[2], 1.0, 0.0, 0.0, 0.0])  # on the bottom face: against the table
    return o, top, bottom


def test_top_grasp_is_pickable_and_the_path_ends_at_contact(box):
    o, top, bottom = box
    lab = PickableLabeller(gripper("i_shape"), CLASS, np.zeros((128, 128), np.float32))
    T = np.array([0.5, -0.35, -o.aabb_min[2], 1.0, 0.0, 0.0, 0.0])
    r = lab.label(T, np.array([bottom, top]), np.random.default_rng(0), HOME_Q)
    assert r.pickable and r.grasp == 1, "the bottom grasp faces the table; the top one is free"
    assert r.q is not None and r.q.shape == (6, 7)
    contact = pose_mul(T, top)
    np.testing.assert_allclose(lab.ik.fk(r.q[-1])[:3], contact[:3], atol=1.5e-3)
    np.testing.assert_allclose(lab.ik.fk(r.q[0])[:3], contact[:3] + np.array([0.0, 0.0, 0.10]), atol=1.5e-3)
    assert not lab.label(T, np.array([bottom]), np.random.default_rng(0), HOME_Q).pickable


def test_a_tall_pile_over_the_approach_blocks_it(box):
    o, top, _ = box
    hm = np.zeros((128, 128), np.float32)
    _, ys = raycast.heightmap_grid(raycast.heightmap_config())
    hm[(ys > -0.2) & (ys < 0.0), :] = 0.35  # a 35 cm band of pile across the map, over the object
    T = np.array([0.5, -0.1, -o.aabb_min[2], 1.0, 0.0, 0.0, 0.0])
    free = PickableLabeller(gripper("i_shape"), CLASS, np.zeros((128, 128), np.float32))
    walled = PickableLabeller(gripper("i_shape"), CLASS, hm)
    assert free.label(T, np.array([top]), np.random.default_rng(1), HOME_Q).pickable
    assert not walled.label(T, np.array([top]), np.random.default_rng(1), HOME_Q).pickable
