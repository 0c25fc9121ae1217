"""Tests of plan.metric: ADD-S and its AUC on identical, offset and symmetric poses."""

import numpy as np
import pytest

from plan.metric import MAX_THRESHOLD, SUCCESS_AUC, adds_auc, adds_distance, evaluate_placement
from rb.geometry import axis_angle_to_quat
from sim import objects

GOAL = np.array([0.1, 0.5, 0.7, 1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def box_points() -> np.ndarray:
    return objects.load("003_cracker_box").points()


def test_identical_poses(box_points):
    r = evaluate_placement(box_points, GOAL, GOAL)
    assert r.adds == pytest.approx(0.0, abs=1e-9) and r.auc == pytest.approx(1.0) and r.success


def test_offset_fails(box_points):
    placed = GOAL.copy()
    placed[:3] += np.array([0.05, -0.05, 0.05]) / np.sqrt(3) * np.sqrt(3)  # 5 cm along each axis
    r = evaluate_placement(box_points, placed, GOAL)
    assert r.auc < SUCCESS_AUC and not r.success
    small = GOAL.copy()
    small[0] += 0.003
    assert evaluate_placement(box_points, small, GOAL).success


def test_auc_is_linear_in_adds():
    assert adds_auc(0.0) == 1.0
    assert adds_auc(MAX_THRESHOLD / 4) == pytest.approx(0.75)
    assert adds_auc(2 * MAX_THRESHOLD) == 0.0
    with pytest.raises(ValueError):
        adds_auc(0.01, max_threshold=0.0)


def test_symmetric_object_is_not_penalised():
    rng = np.random.default_rng(0)
    angle = rng.uniform(0, 2 * np.pi, 4000)
    z = rng.uniform(-0.1, 0.1, 4000)
    cylinder = np.stack([0.04 * np.cos(angle), 0.04 * np.sin(angle), z], axis=1)
    turned = GOAL.copy()
    turned[3:] = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 1.234)  # about the symmetry axis
    assert adds_distance(cylinder, turned, GOAL) < 0.002
    tilted = GOAL.copy()
    tilted[3:] = axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # not a symmetry
    assert adds_distance(cylinder, tilted, GOAL) > 0.01
