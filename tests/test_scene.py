"""Piles, shelf goals, tasks and the pile dataset on disk."""

import json

import mujoco
import numpy as np
import pytest

from rbcore.errors import AssetError, SceneError
from sim import grippers, objects, pile, pile_dataset, shelf, task


def test_pile_is_reproducible_and_round_trips(small_pile, small_pile_config, tmp_path):
    again = pile.simulate_pile(3, small_pile_config)
    assert again.classes == small_pile.classes
    np.testing.assert_array_equal(again.poses, small_pile.poses)
    path = tmp_path / "p.json"
    small_pile.save(path)
    loaded = pile.Pile.load(path)
    np.testing.assert_allclose(loaded.poses, small_pile.poses, atol=1e-8)
    assert loaded.config == small_pile.config and loaded.code_version == small_pile.code_version


def test_pile_rests_in_the_bin_area_on_the_table(small_pile, small_pile_config):
    c = small_pile_config
    assert small_pile.settled
    assert len(small_pile.classes) + len(small_pile.discarded) == c.n_objects
    xy = small_pile.poses[:, :2]
    assert np.all(np.abs(xy - np.asarray(c.bin_center)) < 0.35)
    assert np.all(small_pile.poses[:, 2] > 0.0) and np.all(small_pile.poses[:, 2] < 0.3)


def test_loaded_pile_stays_at_rest_in_the_task_world(task_scene):
    m = task_scene.world.model
    d = task_scene.new_data()
    before = task_scene.world.object_poses(d)
    mujoco.mj_step(m, d, nstep=250)
    moved = np.linalg.norm(task_scene.world.object_poses(d)[:, :3] - before[:, :3], axis=1)
    assert moved.max() < 0.005, f"objects moved {np.round(moved * 1e3, 1)} mm"


def test_the_original_keep_box_removes_what_slid_away_and_resettles_the_rest():
    # Pile 1000 of the evaluation: its pitcher slides to x ~ 0.2 once the bin is gone (20 cm from the arm's base).
    off = pile.default_config()
    off.keep_box = 0.0
    spread = pile.simulate_pile(1000, off)
    c = pile.default_config()
    assert c.keep_box == 0.25  # the default is the original's rule
    boxed = pile.simulate_pile(1000, c)
    outside = ~pile.in_keep_box(spread.classes, spread.poses, c)
    assert outside.any() and pile.in_keep_box(boxed.classes, boxed.poses, c).all()
    assert len(boxed.classes) + len(boxed.discarded) == c.n_objects
    assert len(boxed.classes) <= len(spread.classes) - outside.sum()
    assert boxed.settled and boxed.config["keep_box"] == 0.25
    assert pile.in_keep_box(spread.classes, spread.poses, off).all()  # off: nothing is outside


def _moved_after(p: pile.Pile, c, seconds: float) -> float:
    """The largest displacement (m) of a pile's objects over ``seconds`` once it is loaded at rest."""
    world = pile.build_pile_world(p.classes, c, with_bin=False, visuals=False)
    d = mujoco.MjData(world.model)
    world.set_object_poses(d, p.poses)
    mujoco.mj_step(world.model, d, nstep=round(seconds / c.timestep))
    return float(np.linalg.norm(world.object_poses(d)[:, :3] - p.poses[:, :3], axis=1).max())


def test_a_pile_that_creeps_past_the_window_test_settles_on():
    # Evaluation pile 1036: the window test alone passed while objects still slid (the target then moved 6.5 cm
    # within a second of the task's start); the still test settles on until nothing moves 2 mm in a second.
    window_only = pile.default_config()
    window_only.still_time = 0.0
    c = pile.default_config()
    assert (c.still_time, c.still_tol) == (1.0, 0.002)
    crept, still = pile.simulate_pile(1036, window_only), pile.simulate_pile(1036, c)
    assert crept.settled and still.settled
    assert _moved_after(crept, window_only, 2.0) > 0.01
    assert _moved_after(still, c, 2.0) < 0.005
    bad = pile.default_config()
    bad.still_tol = 0.0
    with pytest.raises(SceneError, match="still_tol"):
        pile.simulate_pile(0, bad)


def test_seed_changes_the_pile(small_pile_config, small_pile):
    other = pile.simulate_pile(4, small_pile_config)
    assert other.classes != small_pile.classes or not np.allclose(other.poses, small_pile.poses)


def test_bad_pile_config_and_file(tmp_path):
    c = pile.default_config()
    c.classes = ("003_cracker_box", "no_such_thing")
    with pytest.raises(SceneError, match="no_such_thing"):
        pile.simulate_pile(0, c)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SceneError, match="malformed"):
        pile.Pile.load(bad)
    with pytest.raises(SceneError, match="not found"):
        pile.Pile.load(tmp_path / "missing.json")


def _slots(g):
    return np.vstack([g.goal_pose[None], g.row_poses])


@pytest.mark.parametrize("layout", sorted(shelf.LAYOUTS))
@pytest.mark.parametrize("face", shelf.FACES)
def test_shelf_goal_fits_the_level_and_faces_the_opening(face, layout):
    from rbcore.geometry import rotate

    c = shelf.layout_config(layout)
    x0, x1, y0, y1 = shelf._inner(c)
    floor = c.goal_level * c.level_height + c.board / 2
    for name in objects.TARGET_CLASSES:
        try:
            g = shelf.shelf_goal(name, face, c, np.random.default_rng(3))
        except SceneError as e:  # too tall for a level with that face: must say so
            assert "does not fit" in str(e)
            continue
        pts = rotate(g.goal_pose[3:], shelf._extent_points(name))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        slots = _slots(g)
        assert np.all(slots[:, 0] + lo[0] >= x0) and np.all(slots[:, 0] + hi[0] <= x1), f"{name} {face}: off the width"
        assert np.all(slots[:, 1] + lo[1] >= y0 - 1e-9), f"{name} {face}: out of the opening"
        assert np.all(slots[:, 1] + hi[1] <= y1), f"{name} {face}: through the back"
        assert np.all(slots[:, 2] + lo[2] > floor) and np.all(slots[:, 2] + lo[2] < floor + 0.005)
        for i in range(len(slots)):  # no two slots overlap
            for j in range(i + 1, len(slots)):
                d = np.abs(slots[i, :2] - slots[j, :2])
                assert d[0] >= hi[0] - lo[0] - 1e-9 or d[1] >= hi[1] - lo[1] - 1e-9, f"{name} {face}: overlap"
        axis = {"front": [1, 0, 0], "left": [0, 1, 0], "right": [0, -1, 0]}[face]
        out = rotate(g.goal_pose[3:], np.array(axis, float))
        assert out[1] < -0.9, f"{name} {face}: face direction {out} does not look out of the opening (-y)"


@pytest.mark.parametrize("face", shelf.FACES)
def test_original_row_stands_at_the_back_with_a_random_goal_slot_in_front(face):
    from rbcore.geometry import rotate

    c = shelf.default_config()
    assert c.layout == "original" and c.center == (0.0, 0.7)
    x0, x1, y0, y1 = shelf._inner(c)
    for name in objects.TARGET_CLASSES:
        goals = [shelf.shelf_goal(name, face, c, np.random.default_rng(k)) for k in range(12)]
        pts = rotate(goals[0].goal_pose[3:], shelf._extent_points(name))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        assert len({round(g.goal_pose[0], 6) for g in goals}) > 1 or x1 - x0 < 2 * (hi[0] - lo[0]) + 3 * c.gap
        for g in goals:
            slots = _slots(g)
            back = slots[:, 1].max()
            assert back + hi[1] == pytest.approx(y1 - c.back_gap), f"{name} {face}: the row is not at the back"
            assert g.goal_pose[1] == pytest.approx(slots[:, 1].min()), "the goal is in the front rank"
            assert g.goal_pose[1] + lo[1] - y0 < hi[1] - lo[1] + c.gap, "another rank would fit in front"
            # Row objects stand on the goal's -x side, or behind it in its column; none on its +x side.
            assert np.all(g.row_poses[:, 0] <= g.goal_pose[0] + 1e-9)
            same = np.isclose(g.row_poses[:, 0], g.goal_pose[0])
            assert np.all(g.row_poses[same, 1] > g.goal_pose[1])
            assert slots[:, 0].min() + lo[0] == pytest.approx(x0 + c.gap) or len(g.row_poses) == 0


@pytest.mark.parametrize("face", shelf.FACES)
def test_compact_row_fills_from_the_plus_x_wall_and_leaves_the_goal_slot_open(face):
    from rbcore.geometry import rotate

    c = shelf.layout_config("compact")
    x_lo, x_hi = c.center[0] - c.width / 2 + c.board, c.center[0] + c.width / 2 - c.board
    y_open = c.center[1] - c.depth / 2
    for name in objects.TARGET_CLASSES:
        try:
            g = shelf.shelf_goal(name, face, c)
        except SceneError:
            continue
        pts = rotate(g.goal_pose[3:], shelf._extent_points(name))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        xs = np.r_[g.goal_pose[0], g.row_poses[:, 0]]
        assert np.all(np.diff(xs) > 0), "the goal slot is the low-x end of the row"
        assert xs[-1] + hi[0] == pytest.approx(x_hi - c.gap), f"{name} {face}: the row does not start at the +x wall"
        assert np.all(np.diff(xs) >= hi[0] - lo[0]), f"{name} {face}: row objects overlap"
        assert len(g.row_poses) <= c.neighbours
        free_beyond = xs[0] + lo[0] - x_lo
        if len(g.row_poses) < c.neighbours:  # too wide for all neighbours: no room for another slot
            assert free_beyond < hi[0] - lo[0] + c.gap
        assert free_beyond >= c.gap - 1e-9
        front = g.goal_pose[1] + lo[1]
        assert front == pytest.approx(y_open + c.front_gap), f"{name} {face}: the row is not at the opening"


def test_unknown_layout_and_row_mode_are_rejected():
    with pytest.raises(SceneError, match="unknown shelf layout 'tall'; known: original, compact"):
        shelf.layout_config("tall")
    c = shelf.default_config()
    c.row = "scattered"
    with pytest.raises(SceneError, match="unknown shelf row mode"):
        shelf.shelf_goal("003_cracker_box", "front", c)


def test_task_parse_accepts_and_rejects():
    assert task.Task.parse("1000:front") == task.Task(1000, "front")
    assert task.Task.parse("7:left:2") == task.Task(7, "left", 2)
    for bad, words in [
        ("1000", "SEED:FACE"),
        ("x:front", "not an integer"),
        ("3:top", "known: front, right, left"),
        ("-1:front", ">= 0"),
        ("1:front:a", "not an integer"),
    ]:
        with pytest.raises(SceneError, match=words):
            task.Task.parse(bad)


def test_task_scene_holds_pile_row_and_target(task_scene, small_pile):
    w = task_scene.world
    n_pile = len(small_pile.classes)
    assert w.n_objects == n_pile + len(task_scene.goal.row_poses)
    assert task_scene.target_class in objects.TARGET_CLASSES
    assert all(c == task_scene.goal.class_name for c in w.object_classes[n_pile:])
    with pytest.raises(SceneError, match="out of range"):
        task.choose_target(small_pile, task.Task(3, "front", 99))


def test_pile_dataset_split_resume_and_foreign_folder(tmp_path, small_pile_config):
    seeds = pile_dataset.split_seeds(1200, 1 / 6)
    assert seeds["train"] == list(range(1000)) and seeds["eval"] == list(range(1000, 1200))
    out = tmp_path / "piles"
    summary = pile_dataset.generate(out, 3, small_pile_config, workers=1, eval_fraction=1 / 3)
    assert summary["generated"] == 3
    files = sorted(p.name for p in out.rglob("pile_*.json"))
    assert files == ["pile_000000.json", "pile_000001.json", "pile_001000.json"]
    (out / "train" / "pile_000001.json").unlink()  # as if killed mid-run
    again = pile_dataset.generate(out, 3, small_pile_config, workers=1, eval_fraction=1 / 3)
    assert again["generated"] == 1 and again["kept_from_before"] == 2
    other = small_pile_config.copy_and_resolve_references()
    other.drop_height = 0.6
    with pytest.raises(SceneError, match="another run"):
        pile_dataset.generate(out, 3, other, workers=1)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "piles" and manifest["splits"]["eval"] == [1000, 1001]


def test_missing_pile_seeds_come_with_a_command_that_keeps_the_folders_piles():
    have = pile_dataset.split_seeds(60, 1 / 6)  # train 0-49, eval 1000-1009
    missing = sorted(set(range(1050)) - set(have["train"]) - set(have["eval"]))  # the default label seeds' rest
    assert pile_dataset.seed_ranges(missing) == "50-999, 1010-1049"
    assert pile_dataset.seed_ranges(range(0, 40, 2), most=3) == "0, 2, 4, ... (17 more ranges)"
    args = pile_dataset.covering_arguments(missing)
    assert args == "--n 1050 --eval-fraction 0.047619"
    got = pile_dataset.split_seeds(1050, 0.047619)
    assert set(got["train"]) >= set(have["train"]) | {m for m in missing if m < 1000}
    assert set(got["eval"]) >= set(have["eval"]) | {m for m in missing if m >= 1000}


def test_task_scene_carries_a_custom_shelf(small_pile):
    c = shelf.default_config()
    c.center = (0.3, 0.6)
    ts = task.build_task_scene(task.Task(3, "front"), "i_shape", pile=small_pile, shelf_config=c)
    assert ts.shelf_config is c
    back = ts.world.model.geom("shelf/back").pos
    assert back[0] == pytest.approx(0.3) and back[1] == pytest.approx(0.6 + c.depth / 2 - c.board / 2)
    assert abs(ts.goal.goal_pose[1] - 0.6) < c.depth / 2


def test_task_scene_takes_a_gripper_spec_or_name_and_refuses_an_unknown_one_first(small_pile, monkeypatch):
    spec = grippers.gripper("l_shape")
    ts = task.build_task_scene(task.Task(3, "front"), spec, pile=small_pile)
    assert ts.gripper is spec and ts.world.gripper is spec
    assert task.build_task_scene(task.Task(3, "front"), "l_shape", pile=small_pile).gripper is spec

    def no_pile(*args, **kwargs):
        raise AssertionError("a pile was made before the gripper was resolved")

    monkeypatch.setattr(task, "load_or_make_pile", no_pile)
    with pytest.raises(AssetError, match="unknown gripper 'v_shape'; known: i_shape, l_shape"):
        task.build_task_scene(task.Task(3, "front"), "v_shape")


def test_targets_are_drawn_among_visible_target_class_objects():
    from sim import pile as pile_lib

    for seed in (1003, 1007):
        p = pile_lib.simulate_pile(seed)
        vis = task.visibility(p)
        assert vis.shape == (len(p.classes),) and np.all((vis >= 0) & (vis <= 1))
        assert np.any(vis < 0.95)  # these piles bury some objects
        t = task.choose_target(p, task.Task(seed, "front"))
        assert vis[t] > task.MIN_VISIBILITY and p.classes[t] in objects.TARGET_CLASSES
        assert task.choose_target(p, task.Task(seed, "left")) == t  # the faces of a seed share the target
    with pytest.raises(SceneError, match="no target-class object with top-down visibility"):
        task.choose_target(p, task.Task(1007, "front"), min_visibility=1.01)
