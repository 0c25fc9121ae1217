"""The placement metric: ADD-S (closest-point distances) and its AUC over thresholds 0..10 cm, as the paper defines it.

ADD-S compares two poses of one object through surface points ``P`` (n, 3) in the object frame: every point at
the placed pose is matched to its nearest point at the goal pose, so symmetric objects are not penalised for an
equivalent pose. The accuracy at a threshold ``t`` is the share of points whose nearest-neighbour distance is at most
``t``; the AUC is the area under that curve over ``N_THRESHOLDS`` thresholds evenly spaced in
``[0, MAX_THRESHOLD]``, divided by ``MAX_THRESHOLD`` (trapezoidal rule), so it lies in [0, 1]. A placement
succeeds when the AUC exceeds 0.9 (the original work's criterion). The area equals (up to the threshold grid)
``1 - mean(min(d, MAX_THRESHOLD)) / MAX_THRESHOLD``: each point's error counts up to 10 cm, so a pose with a few
points far off scores higher than the AUC of its mean distance would.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from rbcore.geometry import transform_points

MAX_THRESHOLD = 0.1  # m
N_THRESHOLDS = 50
SUCCESS_AUC = 0.9


class AddsResult(NamedTuple):
    """ADD-S of a placed pose against a goal pose.

    Attributes:
      adds: Mean nearest-neighbour distance (m) from placed points to goal points.
      auc: Area under the per-point accuracy curve over thresholds 0..``max_threshold``, in [0, 1].
      success: ``auc > SUCCESS_AUC``.
    """

    adds: float
    auc: float
    success: bool


def point_distances(points_obj: np.ndarray, T_world_placed: np.ndarray, T_world_goal: np.ndarray) -> np.ndarray:
    """Nearest-neighbour distances (n,) (m) from the placed to the goal copy of ``points_obj`` (n, 3)."""
    placed = transform_points(T_world_placed, points_obj)
    goal = transform_points(T_world_goal, points_obj)
    dist, _ = cKDTree(goal).query(placed, k=1)
    return np.asarray(dist, dtype=float)


def adds_distance(points_obj: np.ndarray, T_world_placed: np.ndarray, T_world_goal: np.ndarray) -> float:
    """ADD-S (m): the mean of :func:`point_distances` between two poses (7,)."""
    return float(np.mean(point_distances(points_obj, T_world_placed, T_world_goal)))


def distance_auc(
    distances: np.ndarray, max_threshold: float = MAX_THRESHOLD, n_thresholds: int = N_THRESHOLDS
) -> float:
    """AUC in [0, 1] of the accuracy (share of ``distances`` (n,) at most t) over t in [0, max_threshold]."""
    if max_threshold <= 0:
        raise ValueError(f"max_threshold must be positive, got {max_threshold}")
    if n_thresholds < 2:
        raise ValueError(f"n_thresholds must be >= 2, got {n_thresholds}")
    t = np.linspace(0.0, max_threshold, n_thresholds)
    d = np.sort(np.asarray(distances, dtype=float).ravel())
    acc = np.searchsorted(d, t, side="right") / max(len(d), 1)
    return float(np.sum((acc[1:] + acc[:-1]) * np.diff(t)) / 2.0 / max_threshold)


def evaluate_placement(
    points_obj: np.ndarray,
    T_world_placed: np.ndarray,
    T_world_goal: np.ndarray,
    max_threshold: float = MAX_THRESHOLD,
) -> AddsResult:
    """ADD-S, its AUC and the success flag of a placement.

    Args:
      points_obj: (n, 3) surface samples in the object frame (``ObjectClass.points()``).
      T_world_placed: (7,) pose the object came to rest in.
      T_world_goal: (7,) goal pose.
      max_threshold: Largest threshold of the curve (m).
    """
    d = point_distances(points_obj, T_world_placed, T_world_goal)
    auc = distance_auc(d, max_threshold)
    return AddsResult(adds=float(np.mean(d)), auc=auc, success=auc > SUCCESS_AUC)
