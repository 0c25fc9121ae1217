"""Tests of the learned selection (rb.selection) and the reorientbot method on a real task with the shipped scorers."""

import numpy as np
import pytest

from plan import candidates as cand_lib
from plan.planning_scene import pile_heightmap
from rb import pipeline, selection
from rbcore.errors import ConfigError
from rbcore.geometry import quat_angle
from sim import raycast, task
from sim.grippers import GRIPPERS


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


@pytest.mark.parametrize("use_length,screen", [(True, False), (False, False), (True, True)])
def test_select_keeps_the_top_candidates_in_order(scene, use_length, screen):
    ts, scene_hm, pile_hm, T0, goal, picks = scene
    c = selection.default_config()
    c.use_length = use_length
    c.screen_regrasp = screen
    c.top_pickable = 200
    s = selection.select(ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks, np.random.default_rng(1), c)
    # With the regrasp screen, the pool to screen comes back in validity order; the method orders what passes.
    assert (
        s is not None
        and len(s.poses) == (min(c.screen_pool_max, c.top_pickable) if screen else c.top_k)
        and s.scoring_time > 0
    )
    assert len(s.all_poses) == len(s.all_pickable) > c.top_pickable
    # The chosen ones are among the best pickable ones, and the best validities of those.
    assert s.pickable.min() >= np.sort(s.all_pickable)[-c.top_pickable] - 1e-6
    assert np.all((s.validity >= 0) & (s.validity <= 1))
    key = s.length if use_length and not screen else -s.validity
    assert np.all(np.diff(key) >= -1e-6)
    if screen:  # what passed (here every third row), in the order it is planned, and the selection of those rows
        rows = selection.trying_order(s, range(0, len(s.poses), 3), use_length)
        assert sorted(rows) == list(range(0, len(s.poses), 3)) and np.all(np.diff(s.length[rows]) >= 0)
        kept = s.take(rows)
        assert np.array_equal(kept.poses, s.poses[rows]) and np.array_equal(kept.goal_order, s.goal_order[rows])
        assert len(kept.all_poses) == len(s.all_poses)
    for row in s.pick_order:
        assert sorted(row.tolist()) == list(range(len(picks)))  # all 30 pile grasps, by validity
    spread = sorted(s.goal_order[0].tolist())
    assert len(spread) == c.n_goal_grasps == len(set(spread))  # the spread subset of the goal grasps
    for row in s.goal_order:
        assert sorted(row.tolist()) == spread
    again = selection.select(
        ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks, np.random.default_rng(1), c
    )
    assert again is not None and np.array_equal(again.poses, s.poses)  # seeded, deterministic


def test_the_joint_rank_orders_by_validity_times_pickability(scene):
    ts, scene_hm, pile_hm, T0, goal, picks = scene
    c = selection.default_config()
    c.screen_regrasp = False
    c.top_pickable, c.widen_pickable, c.top_k, c.use_length = 200, 600, 40, False
    c.rank = "validity"  # the paper's rule
    args = (ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks)
    paper = selection.select(*args, np.random.default_rng(1), c)
    c.rank = "joint"
    joint = selection.select(*args, np.random.default_rng(1), c)
    assert paper is not None and joint is not None
    product = joint.validity * joint.pickable
    assert np.all(np.diff(product) <= 1e-6)  # tried best product first
    # over more candidates than the paper's rule keeps, the best product is at least the paper's
    assert product[0] >= (paper.validity * paper.pickable).max() - 1e-6
    assert not np.array_equal(joint.poses, paper.poses)
    assert joint.pickable.min() >= np.sort(joint.all_pickable)[-c.widen_pickable] - 1e-6
    # "widen": the paper's rule while its best candidate reaches widen_below, else the joint rank
    c.rank = "widen"
    for below, same_as in ((0.0, paper), (1.01, joint)):
        c.widen_below = below
        widened = selection.select(*args, np.random.default_rng(1), c)
        assert widened is not None and np.array_equal(widened.poses, same_as.poses)
        assert widened.widened == (below > 0.5) and joint.widened and not paper.widened


def test_an_unknown_rank_is_refused():
    c = pipeline.default_config()
    c.methods.reorientbot.rank = "random"
    with pytest.raises(ConfigError, match=r"methods\.reorientbot\.rank 'random'; known: validity, joint, widen"):
        pipeline.validate_config(c)


def test_reorientbot_reorients_and_places(tmp_path):
    # Pile 1006, right face: direct pick-and-place fails; the learned selection's pose plans, settles and is placed.
    ts = task.build_task_scene(task.Task(1006, "right"), "i_shape")
    r = pipeline.run_task(ts, method="reorientbot", seed=0, try_direct=False, out=tmp_path)
    assert r.method == "reorientbot" and r.reoriented and r.success, r.failure
    picture = tmp_path / "selection.png"
    assert picture in r.pictures and picture.stat().st_size > 10_000  # the picture of the selection
    assert tmp_path / "selection.npz" in r.pictures  # the same as data, for `rb view`
    assert r.reorient_planning_time is not None and r.reorient_planning_time > 0


def test_scorers_of_another_gripper_are_refused(tmp_path):
    from learn.scorer import default_dir
    from rbcore.errors import ModelError

    (tmp_path / "pickable_l_shape").symlink_to(default_dir("pickable", GRIPPERS["i_shape"]))
    with pytest.raises(ModelError, match="trained for the 'i_shape' gripper, not 'l_shape'"):
        selection.load_scorers(GRIPPERS["l_shape"], str(tmp_path))


def test_scorers_labelled_with_another_robot_collision_model_are_named(tmp_path):
    g = GRIPPERS["i_shape"]
    assert selection.scorer_world_mismatch(g, "", "capsules") is None  # the shipped ones: capsule labels
    said = selection.scorer_world_mismatch(g, "", "meshes")
    assert said.startswith("the pickable and reorientable scorers of the i_shape gripper (shipped) were trained")
    assert "'capsules' robot collision model, and this run plans with 'meshes'" in said
    assert "--config.robot_collision=meshes" in said
    from rb import eval_settings, pipeline

    c = pipeline.default_config()
    c.robot_collision = "meshes"
    spec = eval_settings.EvalSpec(tmp_path, (g,), ("reorientbot",), (1,), (0,), None, "original", c, 1)
    with pytest.warns(UserWarning, match="this run plans with 'meshes'"):
        eval_settings.validate(spec)  # a warning, before any work: the scores still rank


def test_only_the_pickable_pile_grasps_are_scored(scene):
    ts, scene_hm, pile_hm, T0, goal, picks = scene
    c = selection.default_config()
    c.screen_regrasp = False
    usable = [1, 4, 7]
    s = selection.select(
        ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks, np.random.default_rng(1), c, usable
    )
    assert s is not None and all(sorted(row.tolist()) == usable for row in s.pick_order)
    assert s.goal_order.shape == (c.top_k, c.n_goal_grasps)
    none = selection.select(
        ts.gripper, ts.target_class, scene_hm, pile_hm, T0, goal, picks, np.random.default_rng(1), c, []
    )
    assert none is None  # no pile grasp can be picked: nothing to score


def test_goal_grasps_are_spread_over_the_surface():
    points = np.stack([np.linspace(0.0, 0.09, 10), np.zeros(10), np.zeros(10)], axis=1)
    rng = np.random.default_rng(3)
    three = selection.spread_subset(points, 3, rng)
    chosen = points[three]
    gaps = np.linalg.norm(chosen[:, None] - chosen[None], axis=-1)[np.triu_indices(3, 1)]
    assert len(set(three.tolist())) == 3 and gaps.min() >= 0.03  # spread along the 9 cm line, not bunched
    assert np.abs(chosen[1, 0] - chosen[0, 0]) == np.abs(points[:, 0] - chosen[0, 0]).max()  # the farthest next
    assert selection.spread_subset(points, 20, rng).tolist() == list(range(10))
    again = selection.spread_subset(points, 3, np.random.default_rng(3))
    assert again.tolist() == three.tolist()


def test_ablation_variants_run_their_base_method_with_overrides(monkeypatch):
    from dataclasses import fields

    from rb import reorient_methods as rm

    seen = {}
    monkeypatch.setitem(rm.BASE_METHODS, "reorientbot", lambda ctx, job: seen.update(c=job.config.reorientbot))
    job = rm.ReorientJob(**{f.name: None for f in fields(rm.ReorientJob)} | {"config": rm.default_config()})
    rm.method("reorientbot_k96")(None, job)
    assert seen["c"].top_k == 96 and seen["c"].use_length
    rm.method("reorientbot_no_pickable")(None, job)
    assert not seen["c"].use_pickable and seen["c"].top_k == 10
    rm.method("reorientbot_no_screen")(None, job)
    assert not seen["c"].screen_regrasp and seen["c"].use_pickable
    assert job.config.reorientbot.top_k == 10  # the job's own config is left alone
    block = rm.method_settings("reorientbot_no_length", rm.default_config().to_dict())
    assert block["use_length"] is False and block["top_k"] == 10


def test_scorers_of_another_kind_are_refused(tmp_path):
    from learn.scorer import default_dir
    from rbcore.errors import ModelError

    (tmp_path / "pickable_i_shape").symlink_to(default_dir("reorientable", GRIPPERS["i_shape"]))
    with pytest.raises(ModelError, match="holds a 'reorientable' scorer, not 'pickable'"):
        selection.load_scorers(GRIPPERS["i_shape"], str(tmp_path))


def test_a_missing_scorer_folder_says_how_to_make_it(tmp_path, capsys):
    from rb import cli

    assert cli.main(["run", "--task", "1006:right", "--scorers", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "no pickable scorer for the i_shape gripper" in err and "rb train --config configs/pickable.py" in err
    assert "rb export W --out" in err and len(err.strip().splitlines()) == 1


def test_bench_selection_times_the_real_selection():
    from rb.bench.scoring import bench_selection

    r = bench_selection(1, GRIPPERS["i_shape"], None, repeats=1)
    assert r["gripper"] == "i_shape"  # the name, in the JSON
    assert r["tasks"] == 1 and r["n_goal_grasps"] == selection.default_config().n_goal_grasps
    (row,) = r["per_task"]
    assert row["task"] == "0:front" and row["candidates"] > 1000 and row["scoring_s"] > 0
    assert r["scoring_s_median"] == pytest.approx(row["scoring_s"], abs=1e-4)


def _screen_job(monkeypatch, fallback, passes, plans, harder=None, **overrides):
    """plan_reorientbot on a 12-pose pool (validity order, lengths decreasing) with the pile grasps, the selection,
    the screen (``passes(pose index)``: a goal grasp or None; ``harder``: the same with 32 or more IK restarts,
    default ``passes``) and the transport (``plans``: its plan or None) stubbed; ``overrides``: of the reorientbot
    config (no retry with more IK restarts unless ``retry_restarts`` is given). Returns (the method's result, the
    poses screened, the poses planned, the config); the IK efforts of the searches are ``config.efforts``."""
    harder = harder or passes
    from dataclasses import fields
    from types import SimpleNamespace

    from rb import reorient_methods as rm

    pool = 12
    sel = selection.Selection(
        poses=np.tile(np.arange(pool, dtype=float)[:, None], (1, 7)),
        pick_order=np.zeros((pool, 1), dtype=int),
        goal_order=np.zeros((pool, 1), dtype=int),
        pickable=np.ones(pool),
        validity=np.linspace(1.0, 0.5, pool),
        length=np.linspace(3.0, 1.0, pool),
        all_poses=np.zeros((pool, 7)),
        all_pickable=np.ones(pool),
        scoring_time=0.0,
    )
    screened, planned = [], []

    def screen(ctx, job, R, gi):
        screened.append(int(R[0]))
        return passes(int(R[0])) if ctx.config.ik_restarts < 32 else harder(int(R[0]))

    def transport(ctx, T, R, *a, **k):
        planned.append(int(R[0]))
        return plans

    efforts, scored = [], []
    monkeypatch.setattr(rm, "pickable_pile_grasps", lambda ctx, T, picks: efforts.append(ctx.config.ik_restarts) or [0])
    monkeypatch.setattr(selection, "select", lambda *a, **k: scored.append(1) or sel)
    monkeypatch.setattr(rm, "regrasp_screen", screen)
    monkeypatch.setattr(rm.transport_lib, "plan_transport", transport)
    c = rm.default_config()
    c.reorientbot.screen_fallback = fallback
    c.reorientbot.retry_restarts = 0  # no retry unless asked for
    c.reorientbot.update(overrides)
    job = rm.ReorientJob(
        **{f.name: None for f in fields(rm.ReorientJob)}
        | {
            "config": c,
            "pick_grasps": lambda n: [0],
            "goal": [0],
            "ts": SimpleNamespace(gripper=GRIPPERS["i_shape"], target_class="x"),
            "primitives_config": rm.primitives.default_config(),
        }
    )
    out = rm.plan_reorientbot(_EffortContext(4), job)
    c.efforts, c.scored = efforts, len(scored)
    return out, screened, planned, c


class _EffortContext:
    """A motion context stand-in that knows only its IK effort (``config.ik_restarts``)."""

    def __init__(self, ik_restarts):
        from plan import primitives

        self.config = primitives.with_restarts(primitives.default_config(), ik_restarts)

    def with_restarts(self, n):
        return _EffortContext(n)


@pytest.mark.parametrize("fallback", [True, False])
def test_screen_fallback_plans_the_unscreened_top_k_when_none_passes(monkeypatch, fallback):
    from rb import reorient_methods as rm

    out, screened, planned, c = _screen_job(monkeypatch, fallback, lambda i: None, None)
    assert screened == list(range(12))  # the whole pool was screened, and none passed
    if fallback:  # the paper's rule: the top_k by validity, planned by predicted length
        assert isinstance(out, rm.NoReorientation) and out.stage == "reorient_plan" and out.screened is False
        assert planned == list(range(c.reorientbot.top_k))[::-1]
        assert "planned unscreened" in out.reason
    else:
        assert isinstance(out, rm.NoReorientation) and out.stage == "reorient_plan" and planned == []


@pytest.mark.parametrize("passing", [True, False])
def test_the_choice_says_whether_its_pose_passed_the_screen(monkeypatch, passing):
    from rb import reorient_methods as rm

    out, _, planned, _ = _screen_job(monkeypatch, True, lambda i: 0 if passing and i == 5 else None, object())
    assert isinstance(out, rm.ReorientChoice) and out.screened is passing
    assert planned == ([5] if passing else [9])  # the fallback's first by predicted length: the 10th of the pool


def test_the_next_block_is_screened_only_while_none_has_passed(monkeypatch):
    def run(passing):
        _, screened, planned, _ = _screen_job(
            monkeypatch, True, lambda i: 0 if i in passing else None, None, screen_pool=4
        )
        return screened, planned

    assert run({2})[0] == [0, 1, 2, 3]  # one passed in the first block: no further block
    assert run({6, 10}) == ([0, 1, 2, 3, 4, 5, 6, 7], [6])  # the second block's pass; the third is not screened
    assert run(set())[0] == list(range(12))  # none: the whole pool, then the fallback


def test_a_screen_pool_out_of_order_is_refused():
    c = pipeline.default_config()
    c.methods.reorientbot.screen_pool_max = c.methods.reorientbot.screen_pool - 1
    with pytest.raises(ConfigError, match="screen_pool <= screen_pool_max"):
        pipeline.validate_config(c)


def test_screened_poses_that_do_not_plan_say_so(monkeypatch):
    from rb import reorient_methods as rm

    out, _, planned, _ = _screen_job(monkeypatch, True, lambda i: 0, None)
    assert isinstance(out, rm.NoReorientation) and out.screened is True and "passed the regrasp screen" in out.reason
    assert len(planned) == 10


@pytest.mark.parametrize(
    "harder,screened_ok,searches",
    [
        (None, True, [4]),  # pose 3 passes with 4 restarts: no retry
        (lambda i: 0 if i == 3 else None, True, [4, 32]),  # only the harder search's screen passes
        (lambda i: None, False, [4, 32]),  # neither passes: the first search's unscreened plan is kept
    ],
)
def test_a_search_without_a_screened_plan_is_repeated_with_more_ik_restarts(monkeypatch, harder, screened_ok, searches):
    from rb import reorient_methods as rm

    passes = (lambda i: 0 if i == 3 else None) if harder is None else (lambda i: None)
    out, _, planned, c = _screen_job(monkeypatch, True, passes, object(), harder=harder, retry_restarts=32)
    assert c.efforts == searches
    assert isinstance(out, rm.ReorientChoice) and out.screened is screened_ok
    assert c.scored == 1  # the same pickable pile grasps: scored once
    assert planned[-1] == (3 if screened_ok else 9)


def test_the_retry_screens_only_its_pool(monkeypatch):
    from rb import reorient_methods as rm

    harder = lambda i: 0 if i == 7 else None  # noqa: E731 - passes only beyond the retry's pool of 5
    out, screened, _, c = _screen_job(
        monkeypatch, True, lambda i: None, object(), harder=harder, retry_restarts=32, retry_screen_pool=5
    )
    assert c.efforts == [4, 32] and screened == list(range(12)) + list(range(5))
    assert isinstance(out, rm.ReorientChoice) and out.screened is False
