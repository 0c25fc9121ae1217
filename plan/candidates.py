"""Reorientation candidates (the paper's Sec. IV-A): free xy positions beside the pile x a set of orientations.

Positions: the 10 x 8 grid over the reorientation area of :func:`plan.reorient.default_config`, kept where a
square of side = the object's longest extent is free of the pile in the heightmap (:func:`plan.reorient.
free_positions`). Orientations: the 8^3 = 512 X-Y-Z Euler angle triples with each angle in
``linspace(-pi, pi, 8, endpoint=False)`` (``mode="euler"``), or uniform SO(3) samples (``mode="uniform"``). The
height of each orientation puts the lowest collision-hull vertex ``clearance`` above the table; it is computed once
per orientation and reused at every position. At most 80 x 512 = 40,960 candidates.
"""

from dataclasses import dataclass

import numpy as np
from ml_collections import ConfigDict

from plan import reorient
from rbcore.errors import ConfigError, unknown
from rbcore.geometry import euler_xyz_to_quat, quat_to_mat, random_quat
from sim import objects

MODES = ("euler", "uniform")


@dataclass(frozen=True)
class Candidates:
    """Reorientation candidates of one object class in one scene.

    Attributes:
      poses: (N, 7) candidate T_world_obj, N = len(xy) * len(quats), position-major.
      xy: (P, 2) free positions.
      quats: (M, 4) orientations.
      z: (M,) height of each orientation's origin so that its lowest hull vertex is ``clearance`` up.
      xy_index: (N,) row of ``xy`` per candidate.
      quat_index: (N,) row of ``quats`` per candidate.
    """

    poses: np.ndarray
    xy: np.ndarray
    quats: np.ndarray
    z: np.ndarray
    xy_index: np.ndarray
    quat_index: np.ndarray

    def __len__(self) -> int:
        return len(self.poses)


def euler_orientations(n_per_axis: int = 8) -> np.ndarray:
    """(n^3, 4) quaternions of the Euler grid, each angle in linspace(-pi, pi, n, endpoint=False)."""
    a = np.linspace(-np.pi, np.pi, n_per_axis, endpoint=False)
    grid = np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3)
    return euler_xyz_to_quat(grid)


def distinct_rotations(quats: np.ndarray, decimals: int = 6) -> np.ndarray:
    """Indices (k,) of the first of each group of quaternions (M, 4) that encode the same rotation, ascending.

    The paper's 512 Euler triples hold only 208 distinct rotations (e.g. (pi, 0, pi) and (0, pi, 0) coincide); q and
    -q are one rotation. Rotations are compared by their matrices rounded to ``decimals``.
    """
    mats = np.round(quat_to_mat(np.asarray(quats, dtype=float)).reshape(len(quats), 9), decimals) + 0.0
    _, first = np.unique(mats, axis=0, return_index=True)
    return np.sort(first)


def hull_vertices(class_name: str) -> np.ndarray:
    """All collision-hull vertices (v, 3) of a class, object frame."""
    return objects.load(class_name).hull_vertices()


def resting_heights(class_name: str, quats: np.ndarray, clearance: float) -> np.ndarray:
    """(M,) origin heights putting each orientation's lowest hull vertex ``clearance`` above the table (z = 0)."""
    lowest = np.einsum("mij,vj->mvi", quat_to_mat(quats), hull_vertices(class_name))[..., 2].min(axis=1)
    return clearance - lowest


def reorientation_candidates(
    class_name: str,
    heightmap: np.ndarray,
    mode: str = "euler",
    n_uniform: int = 512,
    rng: np.random.Generator | None = None,
    config: ConfigDict | None = None,
    heightmap_config: ConfigDict | None = None,
    distinct: bool = False,
) -> Candidates:
    """All candidates of a class beside the pile seen in ``heightmap`` (see the module docstring).

    Args:
      class_name: Object class.
      heightmap: (128, 128) pile heightmap (:func:`sim.raycast.heightmap`).
      mode: "euler" (the paper's 512 Euler orientations) or "uniform" (``n_uniform`` samples, needs ``rng``).
      n_uniform: Orientations drawn in uniform mode.
      rng: Generator for uniform mode.
      config: Area, grid and clearance (:func:`plan.reorient.default_config`).
      heightmap_config: Geometry of the heightmap (:func:`sim.raycast.heightmap_config`).
      distinct: Keep one orientation per distinct rotation (:func:`distinct_rotations`).
    """
    c = config or reorient.default_config()
    if mode == "euler":
        quats = euler_orientations()
    elif mode == "uniform":
        if rng is None:
            raise ConfigError("uniform orientation sampling needs an rng (np.random.Generator)")
        if n_uniform < 1:
            raise ConfigError(f"n_uniform must be >= 1, got {n_uniform}")
        quats = random_quat(rng, n_uniform)
    else:
        raise ConfigError(unknown("candidate mode", mode, MODES))
    if distinct:
        quats = quats[distinct_rotations(quats)]
    obj = objects.load(class_name)
    xy = reorient.free_positions(heightmap, obj.longest_extent, c, heightmap_config)
    z = resting_heights(class_name, quats, c.clearance)
    xy_index = np.repeat(np.arange(len(xy)), len(quats))
    quat_index = np.tile(np.arange(len(quats)), len(xy))
    poses = np.concatenate([xy[xy_index], z[quat_index, None], quats[quat_index]], axis=1)
    return Candidates(poses, xy, quats, z, xy_index, quat_index)
