"""Drops reused across planar motions (sim.planar): the grouping, the footprint rule, and agreement with MuJoCo C."""

import numpy as np
import pytest

from plan import candidates as cand_lib
from rbcore.errors import ConfigError
from rbcore.geometry import axis_angle_to_quat, quat_angle, quat_mul, random_quat
from sim import drops, planar
from sim.settle import SettleParams

CLASS = "036_wood_block"
Z = np.array([0.0, 0.0, 1.0])


def _grid_poses(class_name: str, quats: np.ndarray, xy: np.ndarray) -> np.ndarray:
    z = cand_lib.resting_heights(class_name, quats, 0.02)
    return np.concatenate(
        [np.repeat(xy, len(quats), 0), np.tile(z, len(xy))[:, None], np.tile(quats, (len(xy), 1))], axis=1
    )


def test_euler_candidates_fall_into_planar_groups():
    quats = cand_lib.euler_orientations()
    poses = _grid_poses(CLASS, quats, np.array([[0.3, -0.3], [0.6, -0.5], [0.5, -0.4]]))
    classes = planar.planar_classes(poses)
    # The grid's last rotation is a turn about world z: 512 orientations have 26 distinct up axes.
    assert len(classes) == 26
    assert classes.group.shape == (len(poses),)
    # Every pose is its group's representative turned by its yaw about the vertical (and moved along the table).
    rep = poses[classes.reps][classes.group]
    turned = quat_mul(axis_angle_to_quat(Z, classes.yaw), rep[:, 3:])
    assert np.max(quat_angle(turned, poses[:, 3:])) < 1e-6
    np.testing.assert_allclose(rep[:, 2], poses[:, 2], atol=1e-9)


def test_uniform_orientations_share_only_positions():
    quats = random_quat(np.random.default_rng(0), 40)
    poses = _grid_poses(CLASS, quats, np.array([[0.3, -0.3], [0.6, -0.5]]))
    classes = planar.planar_classes(poses)
    assert len(classes) == 40
    np.testing.assert_array_equal(classes.group[:40], classes.group[40:])
    np.testing.assert_allclose(classes.yaw, 0.0, atol=1e-6)


def _sliding_trajectory(n_win: int, step: float) -> drops.DropTrajectories:
    """One made-up drop: slides +x by ``step`` per window for ``n_win`` windows, then settles."""
    k = np.minimum(np.arange(41), n_win)
    windows = np.zeros((1, 41, 7))
    windows[0, :, 0] = 0.4 + step * k
    windows[0, :, 2] = 0.05
    windows[0, :, 3] = 1.0
    result = drops.DropResult(windows[:, n_win], np.array([True]), np.array([False]), np.array([0.1 * n_win]))
    return drops.DropTrajectories(result, windows, np.array([n_win]), 0.1)


def test_transfer_applies_the_footprint_to_each_moved_trajectory():
    c = drops.batched_config()
    c.table_center, c.table_half_size = (0.0, 0.0), (1.0, 1.0, 0.025)
    traj = _sliding_trajectory(n_win=5, step=0.1)  # from x = 0.4 to 0.9, settled after 5 windows
    rep = traj.windows[:, 0]
    poses = np.array(
        [
            [0.4, 0.0, 0.05, 1, 0, 0, 0],  # the representative itself: settles at x = 0.9
            [0.75, 0.0, 0.05, 1, 0, 0, 0],  # moved +0.35: passes x = 1.0 in window 3 (x = 1.05)
            [0.0, 0.75, 0.05, *axis_angle_to_quat(Z, np.pi / 2)],  # turned 90 deg: slides +y, leaves in window 3
            [0.0, 0.0, 0.05, *axis_angle_to_quat(Z, np.pi)],  # turned 180 deg: slides to x = -0.5, stays on
        ]
    )
    classes = planar.PlanarClasses(reps=np.array([0]), group=np.zeros(4, int), yaw=np.array([0, 0, np.pi / 2, np.pi]))
    r = planar.transfer(traj, rep, poses, classes, c)
    np.testing.assert_array_equal(r.settled, [True, False, False, True])
    np.testing.assert_array_equal(r.left_table, [False, True, True, False])
    np.testing.assert_allclose(r.time_to_rest, [0.5, 0.3, 0.3, 0.5])
    np.testing.assert_allclose(r.poses[:, :2], [[0.9, 0.0], [1.05, 0.0], [0.0, 1.05], [-0.5, 0.0]], atol=1e-12)
    # The final orientation is the representative's turned by the yaw.
    assert quat_angle(r.poses[2, 3:], axis_angle_to_quat(Z, np.pi / 2)) < 1e-9


@pytest.fixture(scope="module")
def moved_drops():
    rng = np.random.default_rng(3)
    base = drops.random_drop_poses(CLASS, 3, rng)
    poses = [base]
    for yaw, dxy in ((0.7, (0.1, -0.05)), (-2.0, (-0.2, 0.1))):  # each drop turned and moved twice
        q = quat_mul(axis_angle_to_quat(Z, np.full(3, yaw)), base[:, 3:])
        q[1] = -q[1]  # the same rotation with the other sign
        poses.append(np.concatenate([base[:, :2] + dxy, base[:, 2:3], q], axis=1))
    off = base[:1].copy()
    off[0, :2] = (2.0, 0.0)  # released beyond the table's footprint
    return np.concatenate([*poses, off])


def test_planar_settle_matches_mujoco_c(moved_drops):
    got = planar.settle_planar(CLASS, moved_drops)
    ref = drops.settle_c(CLASS, moved_drops, config=drops.batched_config())
    assert len(got.classes) == 3, "the off-table drop shares its group with the first"
    np.testing.assert_array_equal(got.result.settled, ref.settled)
    np.testing.assert_array_equal(got.result.left_table, ref.left_table)
    assert ref.settled[:9].all() and ref.left_table[9]
    np.testing.assert_allclose(got.result.poses, ref.poses, atol=1e-6)  # quaternion signs included
    np.testing.assert_allclose(got.result.time_to_rest, ref.time_to_rest, atol=1e-9)


def test_planar_settle_matches_mujoco_c_leaving_the_footprint_and_timing_out():
    c = drops.batched_config()
    c.table_center, c.table_half_size = (0.5, -0.4), (0.03, 0.03, 0.025)  # drops topple over its edges
    poses = drops.random_drop_poses(CLASS, 12, np.random.default_rng(5), area=((0.49, 0.51), (-0.41, -0.39)))
    for params in (SettleParams(), SettleParams(horizon=0.3)):
        got = planar.settle_planar(CLASS, poses, params, c).result
        ref = drops.settle_c(CLASS, poses, params, c)
        for field in ("settled", "left_table", "timed_out"):
            np.testing.assert_array_equal(getattr(got, field), getattr(ref, field), err_msg=field)
        np.testing.assert_allclose(got.poses, ref.poses, atol=1e-6)
        np.testing.assert_allclose(got.time_to_rest, ref.time_to_rest, atol=1e-9)
        assert ref.left_table.any() and ~ref.left_table.all(), "the case needs drops on and off the footprint"
    assert ref.timed_out.any()


def test_planar_settle_rejects_worlds_that_moves_change():
    c = drops.batched_config()
    c.table_type = "box"
    with pytest.raises(ConfigError, match="table_type 'plane'"):
        planar.settle_planar(CLASS, drops.random_drop_poses(CLASS, 2, np.random.default_rng(0)), config=c)


def test_planar_settle_in_a_pool_gives_the_same_results(moved_drops):
    from concurrent.futures import ThreadPoolExecutor

    params = SettleParams(horizon=1.0)
    alone = planar.settle_planar(CLASS, moved_drops, params)
    with ThreadPoolExecutor(2) as pool:
        pooled = planar.settle_planar(CLASS, moved_drops, params, executor=pool, chunks=2)
    np.testing.assert_array_equal(pooled.result.poses, alone.result.poses)
    np.testing.assert_array_equal(pooled.result.settled, alone.result.settled)


def test_rb_bench_candidates_reports_agreement_with_direct_simulation(tmp_path):
    import json

    from rb import cli

    out = tmp_path / "c.json"
    argv = ["bench", "candidates", "--n", "1", "--classes", CLASS, "--workers", "1", "--check", "8", "--json", str(out)]
    assert cli.main(argv) == 0
    summary = json.loads(out.read_text())["per_class"][CLASS]
    assert summary["euler"]["mean_simulated"] == 26 and summary["uniform"]["mean_simulated"] == 512
    for mode in ("euler", "uniform"):
        assert summary[mode]["flags_agreement"] == 1.0
        assert summary[mode]["face_agreement"] >= 0.75
        assert all(r["same_as_pool"] for r in summary["rows"][mode])


def test_rb_bench_candidates_rejects_bad_sizes(capsys):
    from rb import cli

    assert cli.main(["bench", "candidates", "--n", "1", "--check", "0"]) != 0
    assert "--check must be >= 1" in capsys.readouterr().err
