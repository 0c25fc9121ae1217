"""Reorientation candidates: counts, free positions, heights and orientation sets."""

import numpy as np
import pytest

from plan import candidates, reorient
from rbcore.errors import ConfigError
from rbcore.geometry import quat_angle, quat_to_mat
from sim import objects, raycast

CLASS = "003_cracker_box"


def test_empty_table_gives_all_40960():
    hm = np.zeros((128, 128), np.float32)
    cands = candidates.reorientation_candidates(CLASS, hm)
    assert len(cands) == 80 * 512 == 40960
    assert len(np.unique(np.round(cands.poses[:, :2], 6), axis=0)) == 80


def test_heights_put_the_lowest_hull_vertex_2cm_up():
    cands = candidates.reorientation_candidates(CLASS, np.zeros((128, 128), np.float32))
    verts = candidates.hull_vertices(CLASS)
    sample = cands.poses[::997]
    low = np.einsum("nij,vj->nvi", quat_to_mat(sample[:, 3:]), verts)[..., 2].min(axis=1) + sample[:, 2]
    np.testing.assert_allclose(low, 0.02, atol=1e-9)


def test_positions_near_the_pile_are_dropped():
    hm = np.zeros((128, 128), np.float32)
    hm[100:128, 0:128] = 0.2  # a wall of pile along the -y edge of the map (rows near 127 = low y)
    cands = candidates.reorientation_candidates(CLASS, hm)
    assert 0 < len(cands.xy) < 80
    xs, ys = raycast.heightmap_grid(raycast.heightmap_config())
    half = objects.load(CLASS).longest_extent / 2
    for x, y in cands.xy:
        rows = np.flatnonzero(np.abs(ys - y) <= half)
        cols = np.flatnonzero(np.abs(xs - x) <= half)
        if rows.size and cols.size:
            assert hm[np.ix_(rows, cols)].max() < reorient.default_config().free_height


def test_euler_and_uniform_orientation_sets():
    q = candidates.euler_orientations()
    assert q.shape == (512, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    rng = np.random.default_rng(0)
    u = candidates.reorientation_candidates(CLASS, np.zeros((128, 128), np.float32), "uniform", 100, rng)
    assert u.quats.shape == (100, 4) and len(u) == 80 * 100
    again = candidates.reorientation_candidates(
        CLASS, np.zeros((128, 128), np.float32), "uniform", 100, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(again.poses, u.poses)
    assert quat_angle(u.quats[:1], u.quats[1:2])[0] > 0
    with pytest.raises(ConfigError, match="rng"):
        candidates.reorientation_candidates(CLASS, np.zeros((128, 128)), "uniform")
    with pytest.raises(ConfigError, match="known: euler, uniform"):
        candidates.reorientation_candidates(CLASS, np.zeros((128, 128)), "sobol")
