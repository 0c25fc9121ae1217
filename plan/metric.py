"""The placement metric: ADD-S (average closest-point distance) and its AUC over thresholds 0..10 cm.

ADD-S compares two poses of one object through surface points ``P`` (n, 3) in the object frame: every point at
the placed pose is matched to its nearest point at the goal pose, so symmetric objects are not penalised for
an equivalent pose. The AUC of the accuracy-vs-threshold curve over thresholds ``t`` in ``[0, max_threshold]``
for a single pose is ``max(0, 1 - ADD-S / max_threshold)`` (the fraction of thresholds the error is below).
A placement succeeds when the AUC exceeds 0.9 (the original work's criterion).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from rb.geometry import transform_points

MAX_THRESHOLD = 0.1  # m
SUCCESS_AUC = 0.9


class AddsResult(NamedTuple):
    """ADD-S of a placed pose against a goal pose.

    Attributes:
      adds: Mean nearest-neighbour distance (m) from placed points to goal points.
      auc: Area under the accuracy curve over thresholds 0..``max_threshold``, in [0, 1].
      success: ``auc > SUCCESS_AUC``.
    """

    adds: float
    auc: float
    success: bool


def adds_distance(points_obj: np.ndarray, T_world_placed: np.ndarray, T_world_goal: np.ndarray) -> float:
    """ADD-S (m) between two poses (7,) of an object with surface points ``points_obj`` (n, 3)."""
    placed = transform_points(T_world_placed, points_obj)
    goal = transform_points(T_world_goal, points_obj)
    dist, _ = cKDTree(goal).query(placed, k=1)
    return float(np.mean(dist))


def adds_auc(adds: float, max_threshold: float = MAX_THRESHOLD) -> float:
    """AUC over thresholds in [0, max_threshold] of one pose with ADD-S error ``adds`` (m)."""
    if max_threshold <= 0:
        raise ValueError(f"max_threshold must be positive, got {max_threshold}")
    return float(max(0.0, 1.0 - adds / max_threshold))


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
    e = adds_distance(points_obj, T_world_placed, T_world_goal)
    auc = adds_auc(e, max_threshold)
    return AddsResult(adds=e, auc=auc, success=auc > SUCCESS_AUC)
