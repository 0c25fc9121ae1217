"""Tests of the learned selection (rb.selection) and the reorientbot method on a real task with the shipped scorers."""

import numpy as np
import pytest

from plan import candidates as cand_lib
from plan.collision import pile_heightmap
from rb import pipeline, selection
from rb.geometry import quat_angle
from sim import raycast, task


def test_distinct_rotations_of_the_euler_grid():
    quats = cand_lib.euler_orientations()
    keep = cand_lib.distinct_rotations(quats)
    assert len(quats) == 512 and len(keep) == 208
    kept = quats[keep]
    # No two kept orientations are one rotation; every dropped one is one of the kept.
    angles = quat_angle(kept[:, None], kept[None])
    assert np.all(angles[~np.eye(len(kept), dtype=bool)] > 1e-3)
    dropped = np.setdiff1d(np.arange(512), keep)
    assert np.all(quat_angle(quats[dropped][:, None], kept[None]).min(axis=1) < 1e-6)


@pytest.fixture(scope="module")
def scene():
    ts = task.build_task_scene(task.Task(1006, "right"), "i_shape")
    d = ts.new_data()
    rng = np.random.default_rng(0)
    c = pipeline.default_config()
    return (
        ts,
        raycast.heightmap(ts.world.model, d),
        pile_heightmap(ts.world, d, exclude=(ts.target,)),
        ts.world.object_poses(d)[ts.target],
        pipeline.goal_grasps(ts, d, rng, c.grasps),
        pipeline.pick_grasps(ts, d, rng, c.grasps),
    )


@pytest.mark.parametrize("use_length", [True, False])
def test_select_keeps_the_top_candidates_in_order(scene, use_length):
    ts, scene_hm, pile_hm, T0, goal, picks = scene
    c = selection.default_config()
    c.use_length = use_length
    c.top_pickable = 200
    s = selection.select(ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks, np.random.default_rng(1), c)
    assert s is not None and len(s.poses) == c.top_k and s.scoring_time > 0
    assert len(s.all_poses) == len(s.all_pickable) > c.top_pickable
    # The chosen ones are among the best pickable ones, and the best validities of those.
    assert s.pickable.min() >= np.sort(s.all_pickable)[-c.top_pickable] - 1e-6
    assert np.all((s.validity >= 0) & (s.validity <= 1))
    key = s.length if use_length else -s.validity
    assert np.all(np.diff(key) >= -1e-6)
    for row in s.pick_order:
        assert sorted(row.tolist()) == list(range(len(picks)))  # all 30 pile grasps, by validity
    for row in s.goal_order:
        assert sorted(row.tolist()) == list(range(len(goal)))
    again = selection.select(
        ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks, np.random.default_rng(1), c
    )
    assert again is not None and np.array_equal(again.poses, s.poses)  # seeded, deterministic


def test_reorientbot_reorients_and_places(tmp_path):
    # Pile 1006, right face: direct pick-and-place fails; the learned selection's pose plans, settles and is placed.
    ts = task.build_task_scene(task.Task(1006, "right"), "i_shape")
    r = pipeline.run_task(ts, method="reorientbot", seed=0, try_direct=False, out=tmp_path)
    assert r.method == "reorientbot" and r.reoriented and r.success, r.failure
    picture = tmp_path / "selection.png"
    assert picture in r.pictures and picture.stat().st_size > 10_000  # the picture of the selection
    assert r.reorient_planning_time is not None and r.reorient_planning_time > 0


def test_scorers_of_another_gripper_are_refused(tmp_path):
    from learn.scorer import default_dir
    from rb.errors import ModelError

    (tmp_path / "pickable_l_shape").symlink_to(default_dir("pickable", "i_shape"))
    with pytest.raises(ModelError, match="trained for the 'i_shape' gripper, not 'l_shape'"):
        selection.load_scorers("l_shape", str(tmp_path))
