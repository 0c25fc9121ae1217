"""Tests of plan.metric: ADD-S and its AUC on identical, offset and symmetric poses."""

import numpy as np
import pytest

from plan.metric import MAX_THRESHOLD, N_THRESHOLDS, SUCCESS_AUC, adds_distance, distance_auc, evaluate_placement
from rbcore.geometry import axis_angle_to_quat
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


def test_auc_of_per_point_distances():
    assert distance_auc(np.zeros(10)) == pytest.approx(1.0)
    # One threshold step's worth of area lost for points just past t = 0.
    assert distance_auc(np.full(4, 1e-6)) == pytest.approx(1.0 - 0.5 / (N_THRESHOLDS - 1))
    assert distance_auc(np.full(10, 2 * MAX_THRESHOLD)) == 0.0
    # Every point at d: the accuracy steps from 0 to 1 at d, so the AUC is about 1 - d / max_threshold.
    assert distance_auc(np.full(7, MAX_THRESHOLD / 4), n_thresholds=1001) == pytest.approx(0.75, abs=2e-3)
    # Half the points far off: the curve tops out at 0.5, whatever their mean distance is.
    half = np.r_[np.zeros(50), np.full(50, 0.5)]
    assert distance_auc(half) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        distance_auc(np.zeros(3), max_threshold=0.0)
    with pytest.raises(ValueError):
        distance_auc(np.zeros(3), n_thresholds=1)


def test_auc_caps_each_point_error_at_the_largest_threshold(box_points):
    """The area equals 1 - mean(min(d, t_max)) / t_max up to the threshold grid, on a real pose error."""
    from plan.metric import point_distances

    flipped = GOAL.copy()
    flipped[3:] = axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), 0.6)
    d = point_distances(box_points, flipped, GOAL)
    expected = 1.0 - np.mean(np.minimum(d, MAX_THRESHOLD)) / MAX_THRESHOLD
    assert distance_auc(d, n_thresholds=2001) == pytest.approx(expected, abs=1e-3)
    r = evaluate_placement(box_points, flipped, GOAL)
    assert r.auc == pytest.approx(expected, abs=0.02) and r.success == (r.auc > SUCCESS_AUC)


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
