"""End-to-end tests of rb.pipeline and the `rb run` / `rb demo` commands on small tasks."""

import contextlib
import json
from types import SimpleNamespace

import numpy as np
import pytest

from plan import grasps as grasps_lib
from plan import primitives, transport
from plan.metric import SUCCESS_AUC
from rb import cli, pipeline, reorient_methods, task_execution
from rbcore.errors import ConfigError
from rbcore.geometry import axis_angle_to_quat, quat_from_two_vectors, rotate
from sim import pile, task
from sim.robot import JOINT_LIMITS, joint_qpos_adr
from sim.suction import Suction


@pytest.fixture(scope="module")
def direct_task(small_pile_config):
    # A 4-object pile whose power drill can be placed right face out without reorientation.
    return task.build_task_scene(task.Task(5, "right"), "i_shape", pile=pile.simulate_pile(5, small_pile_config))


def test_direct_pick_and_place(direct_task):
    r = pipeline.run_task(direct_task, seed=0)
    assert r.direct and not r.reoriented and r.reorient_success is None and r.direct_stage == ""
    assert r.placed and r.success and r.adds_auc > SUCCESS_AUC and r.failure == "" and r.failure_stage == ""
    assert r.robot_contacts == 0 and r.reorient_planning_time is None and r.reorient_trajectory_length is None
    names = [m.name for m in r.motions]
    assert names[:2] == ["place/reach", "place/approach"] and names[-2:] == ["place/insert", "place/retreat"]
    assert all(m.max_tracking_error < 0.02 for m in r.motions)
    assert r.trajectory_length == pytest.approx(sum(m.length for m in r.motions))
    assert r.execution_time > sum(m.execution_time for m in r.motions)  # plus the final hold
    assert 0 < r.planning_time < 10 and r.n_checks > 0 and len(r.arm_motion_times) >= 2
    # The same seed gives the same result.
    again = pipeline.run_task(direct_task, seed=0)
    assert again.adds == r.adds and again.trajectory_length == r.trajectory_length


def test_cli_run_writes_json(tmp_path, capsys):
    out = tmp_path / "result.json"
    rc = cli.main(["run", "--task", "1001:front", "--no-pictures", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "1001:front" in text and "plan s" in text
    raw = json.loads(out.read_text())
    assert raw["task"].startswith("1001:front") and raw["gripper"] == "i_shape"
    assert raw["success"] == (raw["placed"] and raw["adds_auc"] > SUCCESS_AUC)
    assert raw["success"] or raw["failure"]
    assert np.isclose(raw["trajectory_length"], sum(m["length"] for m in raw["motions"]))
    if raw["reoriented"]:  # the task reorients: its rest's poses are written as lists
        assert all(len(raw["rest"][k]) == 7 for k in ("predicted", "planned", "actual"))


@pytest.mark.parametrize(
    ("spec", "message"),
    [("1000:back", "unknown goal face 'back'"), ("x:front", "not an integer"), ("1000", "expected SEED:FACE")],
)
def test_bad_task_specs(spec, message, capsys):
    assert cli.main(["run", "--task", spec, "--no-pictures"]) == 2
    assert message in capsys.readouterr().err


def test_unknown_gripper_is_rejected(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--gripper", "v_shape"])
    assert "invalid choice" in capsys.readouterr().err


def test_heuristic_reorientation_end_to_end():
    # Seed 1003, right (the demo's task): the sugar box's goal grasps are out of reach in the pile; the original
    # heuristic reorients it.
    ts = task.build_task_scene(task.Task(1003, "right"), "i_shape")
    r = pipeline.run_task(ts, method="heuristic", seed=0)
    assert not r.direct and r.direct_stage in transport.TRANSPORT_STAGES
    assert r.reoriented and r.reorient_success and r.method == "heuristic"
    assert r.placed and r.success, r.failure
    stages = {m.name.split("/")[0] for m in r.motions}
    assert stages == {"reorient", "place"}
    assert len(r.arm_motion_times) >= 4
    # The paper's columns: the method's search, and the carry post-grasp -> pre-place -> place only.
    carry = [m for m in r.motions if m.name in pipeline.CARRY_MOTIONS]
    assert len(carry) == 3 and r.reorient_execution_time == pytest.approx(sum(m.execution_time for m in carry))
    length = sum(m.length for m in carry if m.name in pipeline.CARRY_LENGTH_MOTIONS)  # from the post-grasp on
    assert r.reorient_trajectory_length == pytest.approx(length)
    assert 0 < r.reorient_trajectory_length < r.trajectory_length
    assert 0 < r.reorient_execution_time < r.execution_time
    assert 0 < r.reorient_planning_time <= r.planning_time
    # Straight to the reorientation (the evaluation's kept tasks): no direct attempt, no diagnosis.
    again = pipeline.run_task(ts, method="heuristic", seed=0, try_direct=False)
    assert not again.direct and again.direct_stage == "" and again.reoriented


def _spread_pile(seed: int, config=None):
    """A pile simulated without the original's containment rule and the still test (the scenes these tests were
    chosen in)."""
    c = (config or pile.default_config()).copy_and_resolve_references()
    c.keep_box = 0.0
    c.still_time = 0.0
    return pile.simulate_pile(seed, c)


def test_direct_filter_diagnoses_where_it_fails():
    ts = task.build_task_scene(task.Task(1000, "front"), "i_shape", pile=_spread_pile(1000))
    r = pipeline.run_task(ts, method=None, seed=0)
    assert not r.direct and not r.reoriented and not r.placed and not r.success
    assert r.failure_stage == "direct" and r.direct_stage in transport.TRANSPORT_STAGES
    assert r.direct_stage in r.failure
    with pytest.raises(ConfigError, match="unknown reorientation method 'magic'"):
        pipeline.run_task(ts, method="magic")
    with pytest.raises(ConfigError, match="needs a method or try_direct"):
        pipeline.run_task(ts, method=None, try_direct=False)


def test_execution_contact_fails_the_task(small_pile_config):
    # Pile seed 9 (4 objects), right face: the direct plan is found, but at execution link 7 grazes the shelf's
    # top board (the plan keeps 5 mm in free space; the executed arm tracks it within a few mm).
    ts = task.build_task_scene(task.Task(9, "right"), "i_shape", pile=_spread_pile(9, small_pile_config))
    r = pipeline.run_task(ts, method=None, seed=0)
    assert r.direct and r.placed and r.robot_contacts > 0 and not r.success
    assert r.failure_stage == "execution_contact" and "shelf/board" in r.contact_pairs


def test_pick_grasp_order_tries_upward_normals_first_and_drops_downward_ones():
    normals = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 0, -1.0], [0, 0.6, 0.8]])
    g = grasps_lib.GraspSet(np.zeros((4, 3)), normals, np.zeros((4, 7)), np.zeros((4, 2), dtype=int))
    upright = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    assert reorient_methods.pick_grasp_order(upright, g, -0.1) == [1, 3, 0]
    # The object turned upside down (about x): world normals flip in z.
    flipped = np.array([0.0, 0.0, 0.0, *axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.pi)])
    assert reorient_methods.pick_grasp_order(flipped, g, -0.1) == [2, 0]


@pytest.mark.parametrize(
    ("position", "axis", "ok"),
    [
        ((0.5, 0.0, 0.2), (0.0, 0.0, -1.0), True),  # from above
        ((0.5, 0.0, 0.2), (1.0, 0.0, 0.0), True),  # from the robot's side, outwards
        ((0.5, 0.0, 0.2), (-1.0, 0.0, 0.0), False),  # from beyond the object, back at the base
        ((0.5, 0.0, 0.2), (-0.3, 0.0, -0.95), True),  # steep, slightly inwards
        ((0.0, 0.5, 0.7), (0.0, 1.0, 0.0), True),  # into a shelf beside the robot
    ],
)
def test_reachable_approach(position, axis, ok):
    quat = quat_from_two_vectors(np.array([0.0, 0.0, 1.0]), np.array(axis))
    assert primitives.reachable_approach(np.array([*position, *quat]), -0.5) == ok


def test_free_yaw_pick_keeps_the_grasp_point_and_axis_and_fixes_the_put(direct_task):
    from plan.collision import CollisionChecker
    from plan.ik import IKSolver
    from plan.planner import MotionPlanner
    from plan.planning_scene import PlanningScene, pile_heightmap
    from rbcore.geometry import pose_inv, rotate
    from sim.robot import HOME_Q

    ts = direct_task
    d = ts.new_data()
    rng = np.random.default_rng(0)
    T0 = ts.world.object_poses(d)[ts.target]
    checker = CollisionChecker(
        PlanningScene(
            gripper=ts.gripper,
            heightmap=pile_heightmap(ts.world, d, exclude=(ts.target,)),
            target_class=ts.target_class,
            T_world_target=T0,
            static_objects=tuple((ts.goal.class_name, p) for p in ts.goal.row_poses),
        )
    )
    ctx = primitives.MotionContext(
        checker, IKSolver(ts.gripper), MotionPlanner(checker), rng, primitives.default_config(), ts.target_class
    )
    c = pipeline.default_config()
    picks = pipeline.pick_grasps(ts, d, rng, c.grasps)
    z = np.array([0.0, 0.0, 1.0])
    R = T0.copy()
    R[:2] = (0.45, -0.40)
    R[2] += 0.05
    n_planned = 0
    for gi in reorient_methods.pick_grasp_order(T0, picks, c.methods.heuristic_screen.pick_min_normal_z)[:6]:
        pick = primitives.plan_pick(ctx, T0, picks.T_obj_tcp[gi], HOME_Q, free_yaw=True)
        assert primitives.plan_pick(ctx, T0, picks.T_obj_tcp[gi], HOME_Q, free_yaw=True) is pick  # cached
        if pick is None:
            continue
        n_planned += 1
        np.testing.assert_allclose(pick.T_obj_tcp[:3], picks.T_obj_tcp[gi, :3], atol=1e-9)
        cos = rotate(pick.T_obj_tcp[3:], z) @ rotate(picks.T_obj_tcp[gi, 3:], z)
        assert cos > np.cos(np.deg2rad(1.5))
        for p, put in transport.screen_transport(
            ctx, T0, R, picks.T_obj_tcp[gi], np.array([0.0, 0.0, 0.1]), HOME_Q, pick_first=True
        ):
            np.testing.assert_allclose(pose_inv(put.T_tcp_obj), p.T_obj_tcp, atol=5e-3)  # IK tolerances
            break
    assert n_planned > 0


def test_planning_start_is_clipped_into_the_joint_limits():
    # The servos overshoot a limit a little after a motion that ends there; planning from that q must not fail.
    ts = task.build_task_scene(task.Task(1006, "front"), "i_shape")
    d = ts.new_data()
    run = task_execution.TaskRun(ts, d, Suction(ts.world), pipeline.default_config(), None)
    adr = joint_qpos_adr(ts.world.model)
    d.qpos[adr[6]] = JOINT_LIMITS[6, 1] + 0.004
    assert run.q()[6] > JOINT_LIMITS[6, 1]
    assert run.q_plan()[6] == JOINT_LIMITS[6, 1]
    np.testing.assert_array_equal(run.q_plan()[:6], run.q()[:6])


def test_heuristic_yaws_keep_those_facing_the_robot_in_yaw_order():
    upright = np.array([1.0, 0.0, 0.0, 0.0])
    quats = reorient_methods.heuristic_yaws(upright, np.array([1.0, 0.0, 0.0]), 16, 45.0)
    normals = np.array([rotate(q, np.array([1.0, 0.0, 0.0])) for q in quats])
    # 16 yaws 22.5 deg apart: -x itself and two on each side within 45 deg.
    assert len(quats) == 5 and any(np.allclose(n, [-1.0, 0.0, 0.0], atol=1e-9) for n in normals)
    angles = np.degrees(np.arccos(np.clip(-normals[:, 0] / np.linalg.norm(normals[:, :2], axis=1), -1, 1)))
    assert angles.max() <= 45.0 + 1e-9
    turns = [np.angle(complex(q[0], q[3]) ** 2) for q in quats]  # the yaw turning the upright pose (about z)
    assert np.all(np.diff(turns) > 0)  # increasing from -pi, as the original tries them
    assert len(reorient_methods.heuristic_yaws(upright, np.array([0.0, 0.0, 1.0]), 16, 45.0)) == 16  # a top face


def test_centroid_grasp_is_the_goal_grasp_nearest_the_centroid():
    points = np.array([[0.0, 0.05, 0.0], [0.11, 0.02, 0.0], [0.3, 0.0, 0.0]])
    g = grasps_lib.GraspSet(points, np.zeros((3, 3)), np.zeros((3, 7)), np.zeros((3, 2), dtype=int))
    assert reorient_methods.centroid_grasp(g) == 1  # centroid of the points: (0.137, 0.023, 0)
    with pytest.raises(ConfigError):
        reorient_methods.centroid_grasp(grasps_lib.GraspSet(*(a[:0] for a in g)))


def test_the_result_table_explains_its_columns():
    # `rb run` / `rb demo` printed AUC, exec s, traj rad and the rest without saying what they are.
    r = pipeline.TaskResult(
        task="1003:right:3",
        gripper="i_shape",
        method="reorientbot",
        target_class="004_sugar_box",
        direct=False,
        direct_stage="reachable",
        reoriented=True,
        reorientations=1,
        reorient_success=True,
        placed=True,
        adds=0.004,
        adds_auc=0.977,
        success=True,
        adds_success=True,
        planning_time=13.6,
        execution_time=23.1,
        trajectory_length=25.5,
        reorient_planning_time=12.0,
        reorient_execution_time=3.5,
        reorient_trajectory_length=2.8,
        reorient_screened=True,
        rest=None,
        robot_contacts=0,
        contact_pairs="",
        n_checks=1000,
        arm_motion_times=(),
        motions=(),
        failure_stage="",
        failure="",
    )
    lines = pipeline.format_results([r]).splitlines()
    head = lines[0]
    assert lines[2].startswith("1003:right:3") and "0.977" in lines[2] and lines[3] == "success 1/1; direct 0/1"
    legend = " ".join(line.strip() for line in lines[4:])
    assert legend.startswith("columns: ") and max(len(line) for line in lines[4:]) <= len(head)
    for column in ("direct", "reor.", "placed", "AUC", "ok", "plan s", "exec s", "traj rad"):
        assert column in head and f"{column}: " in legend, column
    assert f"AUC > {SUCCESS_AUC:g}" in legend and "sum |dq|" in legend


class _PickRun:
    """A TaskRun stand-in for execute_transport's pick: records the motions, and the cup touches the target only
    while ``contact`` says so (the approach can stop on a touch that is lost before the suction turns on)."""

    def __init__(self, contact_after_approach: bool):
        import mujoco

        self.m = mujoco.MjModel.from_xml_string("<mujoco/>")
        self.d = mujoco.MjData(self.m)
        self.ts = type("TS", (), {"target": 3})()
        self.planning_time = 0.0
        self.released: dict[str, np.ndarray] = {}
        self.moves: list[str] = []
        self.contact = False
        self.contact_after_approach = contact_after_approach
        run = self

        class _Cup:
            def touching(self, d):
                return run.ts.target if run.contact else None

            def grasp(self, m, d):
                return self.touching(d)

            @contextlib.contextmanager
            def letting_go(self, d):
                yield

        self.suction = _Cup()

    def move(self, name, path, until=None):
        self.moves.append(name.split("/")[1])
        stage = self.moves[-1]
        if stage == "approach":  # touched on the way, then (maybe) lost the contact while coming to rest
            self.contact = True
            stopped = until(self.m, self.d)
            self.contact = self.contact_after_approach
            return stopped
        if stage == "seek":
            self.contact = True
            return until(self.m, self.d)
        return False

    def q_plan(self):
        return np.zeros(7)

    def picture(self, name):
        pass

    def target_pose(self):
        return np.array([0, 0, 0, 1.0, 0, 0, 0])


@pytest.mark.parametrize("kept", [True, False])
def test_a_pick_whose_touch_was_lost_drives_on_until_contact(monkeypatch, kept):
    """The approach stops at the first touch; if the cup has lost it when the arm comes to rest (object pushed
    away, cup bounced off), the seek drives on along the suction axis instead of turning suction on in the air."""
    run = _PickRun(contact_after_approach=kept)
    monkeypatch.setattr(primitives, "straight_line", lambda ctx, q, T: np.zeros((2, 7)))
    monkeypatch.setattr(primitives, "translate_local", lambda T, v: T)
    monkeypatch.setattr(task_execution, "_tcp_pose", lambda m, d: np.array([0, 0, 0, 1.0, 0, 0, 0]))
    monkeypatch.setattr(task_execution.transport, "replan_put", lambda *a: None)
    ik = SimpleNamespace(fk=lambda q: np.zeros(7))
    ctx = SimpleNamespace(ik=ik, config=primitives.default_config())
    path = np.zeros((2, 7))
    plan = SimpleNamespace(
        to_pregrasp=path,
        pick=SimpleNamespace(approach=path, lift=path),
        transfer=path,
        put=SimpleNamespace(insert=path),
    )
    assert task_execution.execute_transport(run, ctx, plan, np.zeros(7), np.zeros(3), "reorient") == ""
    pick = ["reach", "approach", "lift"] if kept else ["reach", "approach", "seek", "lift"]
    assert run.moves == [*pick, "transfer", "insert", "retreat"]


def test_a_failed_regrasp_is_followed_by_another_reorientation(monkeypatch):
    # max_reorientations > 1 (the variant reorientbot_twice; any method's block may set it): the first regrasp is
    # made to fail (the pipeline's own transport planner returns nothing for its first two calls: the regrasp and
    # its retry), so the object is reoriented again from where it rests, then regrasped and placed.
    ts = task.build_task_scene(task.Task(1003, "right"), "i_shape")
    real = transport.plan_transport
    calls = []

    def plan_transport(*args, **kwargs):
        calls.append(1)
        return None if len(calls) <= 2 else real(*args, **kwargs)

    proxy = SimpleNamespace(**{k: getattr(transport, k) for k in dir(transport) if not k.startswith("__")})
    proxy.plan_transport = plan_transport
    monkeypatch.setattr(pipeline, "transport", proxy)
    c = pipeline.default_config()
    c.methods.heuristic.max_reorientations = 2
    assert reorient_methods.max_reorientations("heuristic", c.methods) == 2
    assert reorient_methods.max_reorientations("reorientbot_twice", c.methods) == 2
    assert reorient_methods.max_reorientations("reorientbot", c.methods) == 1
    r = pipeline.run_task(ts, method="heuristic", seed=0, config=c, try_direct=False)
    assert r.reorientations == 2 and r.reoriented and len(calls) >= 3, r.failure
    assert [m.name for m in r.motions].count("reorient/transfer") == 2
    assert r.placed and r.success, r.failure
    bad = pipeline.default_config()
    bad.methods.reorientbot.max_reorientations = 0
    with pytest.raises(ConfigError, match="max_reorientations must be >= 1"):
        pipeline.validate_config(bad)
    bad = pipeline.default_config()
    bad.methods.heuristic.max_reorientations = 0  # any block that sets it
    with pytest.raises(ConfigError, match=r"methods\.heuristic\.max_reorientations must be >= 1"):
        pipeline.validate_config(bad)
