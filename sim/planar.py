"""Drops reused across planar motions: one simulation for every release that differs only where it is on the table.

On a flat table, a drop released at pose T and one released at ``g T`` -- ``g`` a translation along the table and
a turn about the vertical -- are the same motion moved by ``g``: gravity, the plane and isotropic friction
(elliptic cones) are unchanged by ``g``, and so is the window settle test, which compares poses with themselves.
Only the table's *footprint* is not; whether a moved trajectory leaves it is decided afresh on the moved window
poses. Releases are therefore grouped by the world's up axis seen in the object frame and their height
(:func:`planar_classes`); one member of each group is simulated with MuJoCo C on an infinite table recording its
window poses (:func:`sim.drops.drop_trajectories_c`), and every member gets that trajectory moved to its own
release (:func:`transfer`). The paper's 40,960 candidates of a pile (80 positions x 512 Euler orientations whose
last rotation is a turn about world z) fall into 26 such groups; uniform SO(3) orientations share only positions.

The moved results equal a direct simulation's up to floating-point rounding, which a toppling drop can amplify
like any tiny perturbation of its release (docs/BENCHMARKS.md measures the agreement).
"""

import functools
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import ConfigError
from rbcore.geometry import axis_angle_to_quat, quat_mul, quat_to_mat
from sim import drops
from sim.settle import DROP_SETTLE, SettleParams

_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PlanarClasses:
    """Releases grouped by what they do on an infinite table.

    Attributes:
      reps: (G,) row of the poses simulated for each group (its first member).
      group: (N,) group of each pose.
      yaw: (N,) turn about world z (rad) taking the group's representative's orientation to the pose's.
    """

    reps: np.ndarray
    group: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.reps)


def planar_classes(poses: np.ndarray, tol: float = 1e-6) -> PlanarClasses:
    """Groups release poses (N, 7) equal up to a planar motion: up axis in the object frame and height equal
    within ``tol`` (members of a group may thus differ by up to ~``tol`` in tilt and height; rounding at a group's
    border can split it, which costs one more simulation)."""
    poses = drops.check_poses(poses)
    R = quat_to_mat(poses[:, 3:])
    key = np.round(np.concatenate([R[:, 2, :], poses[:, 2:3]], axis=1) / tol).astype(np.int64)
    _, reps, group = np.unique(key, axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    M = R @ np.swapaxes(R[reps][group], 1, 2)  # R_pose R_rep^T: a turn about z
    yaw = np.arctan2(M[:, 1, 0], M[:, 0, 0])
    return PlanarClasses(reps=reps, group=group, yaw=yaw)


def transfer(
    traj: drops.DropTrajectories,
    rep_poses: np.ndarray,
    poses: np.ndarray,
    classes: PlanarClasses,
    config: ConfigDict | None = None,
) -> drops.DropResult:
    """The results of drops released at ``poses`` (N, 7), from their groups' trajectories ``traj`` (simulated from
    ``rep_poses`` (G, 7)): each trajectory is moved to the release, and the drop ends at the first window that
    the moved pose is off the table's footprint, else where the trajectory ended (settled, below the table or
    at the horizon), as :func:`sim.drops.settle_c` decides it."""
    c = config or drops.batched_config()
    g = classes.group
    cos, sin = np.cos(classes.yaw)[:, None], np.sin(classes.yaw)[:, None]
    rel = traj.windows[:, :, :2][g] - rep_poses[g, None, :2]  # (N, K + 1, 2)
    x = cos * rel[..., 0] - sin * rel[..., 1] + poses[:, None, 0]
    y = sin * rel[..., 0] + cos * rel[..., 1] + poses[:, None, 1]
    n_win = traj.n_windows[g]
    k = np.arange(x.shape[1])
    moved = np.stack([x, y, traj.windows[:, :, 2][g]], axis=-1)
    out = drops.off_table(moved, c) & (k >= 1) & (k <= n_win[:, None])
    off = out.any(axis=1)
    end = np.where(off, out.argmax(axis=1), n_win)
    rows = np.arange(len(poses))
    final_xy = np.stack([x[rows, end], y[rows, end]], axis=1)
    final = traj.windows[g, end]
    turn = axis_angle_to_quat(_Z, classes.yaw)
    q = quat_mul(turn, final[:, 3:])
    # The same rotation with the sign a simulation from this release would carry (MuJoCo keeps it continuous).
    sign = np.sign(np.sum(quat_mul(turn, rep_poses[g, 3:]) * poses[:, 3:], axis=1))
    q = q * np.where(sign < 0, -1.0, 1.0)[:, None]
    t = np.where(end == n_win, traj.result.time_to_rest[g], end * traj.window_time)
    return drops.DropResult(
        poses=np.concatenate([final_xy, final[:, 2:3], q], axis=1),
        settled=~off & traj.result.settled[g],
        left_table=off | traj.result.left_table[g],
        time_to_rest=t,
    )


@dataclass(frozen=True)
class PlanarSettle:
    """Drops settled through their planar groups: the results (in the poses' order) and how many were simulated."""

    result: drops.DropResult
    classes: PlanarClasses


def check_physics(config: ConfigDict) -> None:
    """Raises ConfigError for a drop world that planar moves change (a box table, whose edges the drops can meet,
    or pyramidal cones)."""
    if config.table_type != "plane" or config.cone != "elliptic":
        raise ConfigError(
            f"planar groups need a drop world unchanged by moves along the table and turns about the vertical: "
            f"table_type 'plane' and cone 'elliptic' (got {config.table_type!r}, {config.cone!r}); "
            "use sim.drops.settle_c"
        )


def settle_planar(
    class_name: str,
    poses: np.ndarray,
    params: SettleParams = DROP_SETTLE,
    config: ConfigDict | None = None,
    executor: Executor | None = None,
    chunks: int = 1,
) -> PlanarSettle:
    """Settles drops released at ``poses`` (N, 7) by simulating one per planar group with MuJoCo C.

    With ``executor`` (e.g. a process pool), the groups' simulations are split into ``chunks`` calls on it.
    The results are :func:`sim.drops.settle_c`'s, up to rounding (module docstring). Raises ConfigError for a
    drop world that planar moves change (:func:`check_physics`).
    """
    c = config or drops.batched_config()
    check_physics(c)
    poses = drops.check_poses(poses)
    classes = planar_classes(poses)
    reps = poses[classes.reps]
    run = functools.partial(drops.drop_trajectories_c, class_name, params=params, config=c)
    if executor is None or chunks <= 1 or len(reps) < 2:
        traj = run(reps)
    else:
        traj = drops.DropTrajectories.concatenate(list(executor.map(run, np.array_split(reps, min(chunks, len(reps))))))
    return PlanarSettle(transfer(traj, reps, poses, classes, c), classes)
