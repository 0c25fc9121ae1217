"""Tests of plan.collision, plan.planning_scene and plan.self_collision_pairs: known colliding/free
configurations, margins, the pile height field, the target and held objects, the self-collision derivation, and
coarse-vs-dense edge checking."""

import json

import mujoco
import numpy as np
import pytest

from plan.collision import CollisionChecker
from plan.ik import IKSolver
from plan.planner import MotionPlanner
from plan.planning_scene import Box, PlanningScene, pile_heightmap
from plan.self_collision_pairs import derive_self_collision, self_collision, self_collision_path
from rbcore.geometry import quat_from_two_vectors
from sim import scene
from sim.collision_models import COLLISION_MODELS
from sim.grippers import GRIPPERS
from sim.robot import HOME_Q, JOINT_LIMITS

DOWN = quat_from_two_vectors(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))
FOLDED = np.array([0.0, -np.pi / 4, 0.0, -3.0, 0.0, 0.3, np.pi / 4])
WALL = Box("wall", (0.5, 0.0, 0.15), (0.2, 0.02, 0.15))


@pytest.fixture(scope="module")
def ik() -> IKSolver:
    return IKSolver(GRIPPERS["i_shape"])


def _q_at(ik: IKSolver, pos, quat=DOWN, seed=0) -> np.ndarray:
    r = ik.solve(np.array([*pos, *quat]), q_init=HOME_Q, rng=np.random.default_rng(seed), free_yaw=True)
    assert r.converged
    return r.q


@pytest.mark.parametrize("gripper", ["i_shape", "l_shape"])
def test_home_is_free(gripper):
    cc = CollisionChecker(PlanningScene(gripper=GRIPPERS[gripper]))
    report = cc.check(HOME_Q)
    assert report.valid and report.pairs == () and cc.is_valid(HOME_Q)


def test_arm_into_table(ik):
    cc = CollisionChecker(PlanningScene())
    q = _q_at(ik, (0.5, 0.0, -0.03))
    report = cc.check(q, margin=0.0)
    assert not report.valid and ("gripper/cup", "table") in report.pairs and report.min_distance < 0


def test_arm_into_shelf(ik):
    cc = CollisionChecker(PlanningScene())
    q = _q_at(ik, (0.1, 0.62, 0.31))  # through the middle level's board
    report = cc.check(q, margin=0.0)
    assert not report.valid and ("gripper/cup", "shelf/board1") in report.pairs


def test_folded_arm_self_collision():
    cc = CollisionChecker(PlanningScene(shelf=False))
    report = cc.check(FOLDED, margin=0.0)
    assert not report.valid
    assert all(a.startswith(("panda/", "gripper/")) and b.startswith(("panda/", "gripper/")) for a, b in report.pairs)
    assert ("gripper/body", "panda/link3_c0") in report.pairs


def test_out_of_limits():
    cc = CollisionChecker(PlanningScene())
    q = HOME_Q.copy()
    q[3] = 0.5
    report = cc.check(q)
    assert not report.valid and report.out_of_limits == (3,) and not cc.is_valid(q)


def test_margin(ik):
    cc = CollisionChecker(PlanningScene(boxes=(WALL,)), margin=0.005)
    q = _q_at(ik, (0.5, 0.0, 0.303))  # cup 3 mm above the wall's top
    assert cc.check(q, margin=0.0).valid
    report = cc.check(q)
    assert not report.valid and report.pairs == (("gripper/cup", "wall"),)
    assert 0.0 < report.min_distance < 0.005
    assert cc.is_valid(q, margin=0.002)


def test_pile_heightfield_orientation(ik):
    hm = np.zeros((128, 128), np.float32)
    hm[:20, :20] = 0.2  # image convention: row 0 = +y edge, column 0 = -x edge
    cc = CollisionChecker(PlanningScene(heightmap=hm, shelf=False))
    corner = (0.5 - 0.254 + 0.03, 0.254 - 0.03)
    hit = cc.check(_q_at(ik, (corner[0], corner[1], 0.15)), margin=0.0)
    assert not hit.valid and any("pile" in p for p in hit.pairs)
    mirrored = cc.check(_q_at(ik, (corner[0], -corner[1], 0.15)), margin=0.0)
    assert mirrored.valid
    assert cc.check(_q_at(ik, (corner[0], corner[1], 0.21)), margin=0.0).valid

    # The pre-IK test reads the same (dilated) field: the block's height inside, the table top beside it.
    assert cc.surface_height(*corner) == pytest.approx(0.2)
    assert cc.surface_height(corner[0], -corner[1]) == 0.0
    assert cc.surface_height(2.0, 2.0) == 0.0  # off the map
    assert CollisionChecker(PlanningScene(shelf=False)).surface_height(*corner) == 0.0  # no pile


def test_pile_heightmap_excludes_target():
    slots = [
        scene.ObjectSlot("003_cracker_box", np.array([0.45, 0.0, 0.04, 1.0, 0.0, 0.0, 0.0])),
        scene.ObjectSlot("004_sugar_box", np.array([0.6, 0.1, 0.03, 1.0, 0.0, 0.0, 0.0])),
    ]
    spec = scene.new_world_spec()
    scene.add_objects(spec, slots, None)
    world = scene.compile_world(spec, slots, None)
    d = mujoco.MjData(world.model)
    mujoco.mj_kinematics(world.model, d)
    full = pile_heightmap(world, d)
    without = pile_heightmap(world, d, exclude=[0])
    col, row = round((0.45 - 0.5) / 0.004 + 63.5), round(63.5 - 0.0 / 0.004)
    assert full[row, col] > 0.03 and without[row, col] == 0.0
    col2, row2 = round((0.6 - 0.5) / 0.004 + 63.5), round(63.5 - 0.1 / 0.004)
    assert without[row2, col2] > 0.02
    assert np.array_equal(world.object_poses(d)[0], slots[0].pose)  # d untouched


def test_target_hulls_and_removal(ik):
    T_target = np.array([0.5, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    cc = CollisionChecker(PlanningScene(target_class="003_cracker_box", T_world_target=T_target, shelf=False))
    q = _q_at(ik, (0.5, 0.0, 0.08))  # cup inside the box
    report = cc.check(q, margin=0.0)
    assert not report.valid and all("target/003_cracker_box/hull" in a + b for a, b in report.pairs)
    cc.set_target_pose(None)
    assert cc.check(q, margin=0.0).valid
    cc.set_target_pose(T_target + np.array([0.0, 0.5, 0, 0, 0, 0, 0]))
    assert cc.check(q, margin=0.0).valid
    cc.set_target_pose(T_target)
    assert not cc.check(q, margin=0.0).valid


def test_spare_gripper_lets_only_the_gripper_touch_the_target(ik):
    T_target = np.array([0.5, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    cc = CollisionChecker(PlanningScene(target_class="003_cracker_box", T_world_target=T_target, shelf=False))
    cup_in = _q_at(ik, (0.5, 0.0, 0.08))  # only the gripper's geoms reach into the box
    arm_in = _q_at(ik, (0.5, 0.0, 0.0))  # link 7 does too
    assert not cc.is_valid(cup_in, margin=0.0) and not cc.is_valid(arm_in, margin=0.0)
    with cc.spare_gripper():
        assert cc.is_valid(cup_in, margin=0.0)
        report = cc.check(arm_in, margin=0.0)
        assert not report.valid and report.pairs
        assert all(a.startswith("panda/link") and "target/" in b for a, b in report.pairs)
    assert not cc.is_valid(cup_in, margin=0.0)  # counted again after the block
    assert cc.check(cup_in, margin=0.0).pairs


def test_held_object(ik):
    cc = CollisionChecker(PlanningScene(shelf=False))
    q = _q_at(ik, (0.5, 0.0, 0.1))
    assert cc.check(q, margin=0.0).valid
    # The box hangs 15 cm below the cup (tcp z points down here): it reaches into the table.
    cc.attach("003_cracker_box", np.array([0.0, 0.0, 0.15, 1.0, 0.0, 0.0, 0.0]))
    report = cc.check(q, margin=0.0)
    assert cc.held == "003_cracker_box"
    assert not report.valid and all("held/003_cracker_box" in a + b and "table" in a + b for a, b in report.pairs)
    # Overlapping the gripper itself is not a collision.
    cc.attach("003_cracker_box", np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    assert cc.check(HOME_Q, margin=0.0).valid
    # ... but the rest of the arm is: with the box held 0.2 m off the suction axis, some configurations that
    # are free without it make the box hit a link.
    rng = np.random.default_rng(0)
    offset = np.array([0.2, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])
    found = False
    for _ in range(3000):
        qr = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])
        cc.detach()
        if not cc.check(qr, margin=0.0).valid:
            continue
        cc.attach("003_cracker_box", offset)
        report = cc.check(qr, margin=0.0)
        if any("held/" in a + b and "panda/link" in a + b for a, b in report.pairs):
            found = True
            break
    assert found
    cc.detach()
    assert cc.check(q, margin=0.0).valid


@pytest.mark.parametrize("collision", sorted(COLLISION_MODELS))
@pytest.mark.parametrize("gripper", ["i_shape", "l_shape"])
def test_self_collision_file_is_reproducible(gripper, collision):
    g, c = GRIPPERS[gripper], COLLISION_MODELS[collision]
    path = self_collision_path(g, c)
    assert path.name == f"self_collision_{gripper}{'' if collision == 'capsules' else '_' + collision}.json"
    assert path.is_file(), f"missing {path}; run python -m plan.self_collision_pairs"
    assert json.loads(path.read_text()) == derive_self_collision(g, c).to_json()
    sc = self_collision(g, c)
    assert (sc.gripper, sc.collision) == (gripper, collision)
    assert len(sc.kept) == len(sc.hit_fraction) > 10
    suffix = "c0" if collision == "capsules" else "hull"
    assert (f"panda/link6_{suffix}", f"panda/link7_{suffix}") in sc.adjacent
    assert all(0.0 <= f < sc.always_fraction for f in sc.hit_fraction)


def test_never_pairs_stay_apart():
    fresh = derive_self_collision(GRIPPERS["i_shape"], n_samples=3000, seed=1, near_distance=0.0)
    # Nothing the cached derivation calls "never" (within 2 cm) touches in fresh samples.
    assert set(self_collision(GRIPPERS["i_shape"]).never) <= set(fresh.never)


def test_coarse_edge_check_implies_dense_free():
    hm = np.zeros((128, 128), np.float32)
    hm[30:70, 40:90] = 0.12
    cc = CollisionChecker(PlanningScene(heightmap=hm, boxes=(WALL,)), margin=0.005)
    planner = MotionPlanner(cc)
    rng = np.random.default_rng(0)
    n_accepted = 0
    n_near = 0
    while n_accepted < 300:
        q0 = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])
        if not cc.is_valid(q0):
            continue
        step = rng.normal(size=7)
        q1 = np.clip(q0 + step / np.linalg.norm(step) * rng.uniform(0.05, 0.8), JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])
        if not cc.is_valid(q1) or not planner.edge_valid(q0, q1):
            continue
        n_accepted += 1
        n_near += not cc.is_valid(q0, margin=0.05)
        assert cc.first_invalid_on_segment(q0, q1, max_step=0.001, margin=0.0) is None
    assert n_near > 30  # the sample does come close to obstacles


def test_negative_margin_tolerates_that_much_penetration(ik):
    cc = CollisionChecker(PlanningScene())
    q = _q_at(ik, (0.5, 0.0, -0.003))  # the cup 3 mm into the table
    assert not cc.check(q, margin=0.0).valid
    assert cc.check(q, margin=-0.01).valid and cc.is_valid(q, margin=-0.01)
    deep = _q_at(ik, (0.5, 0.0, -0.02))
    assert not cc.is_valid(deep, margin=-0.01)


def test_pile_objects_collide_and_can_be_left_out(ik):
    box = np.array([0.5, 0.0, 0.036, 1.0, 0.0, 0.0, 0.0])
    cc = CollisionChecker(PlanningScene(pile_objects=(("003_cracker_box", box),)))
    q = _q_at(ik, (0.5, 0.0, 0.05))  # the cup inside the box
    report = cc.check(q, margin=0.0)
    assert not report.valid and any(a.startswith("pile0/") or b.startswith("pile0/") for a, b in report.pairs)
    cc.ignore_pile(True)
    assert cc.is_valid(q, margin=0.0)
    cc.ignore_pile(False)
    assert not cc.is_valid(q, margin=0.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_refused_by_every_planning_entry(ik, bad):
    from rbcore.errors import PlanError

    cc = CollisionChecker(
        PlanningScene(target_class="004_sugar_box", T_world_target=np.array([0.5, 0, 0.1, 1, 0, 0, 0]))
    )
    q = HOME_Q.copy()
    q[2] = bad
    assert not cc.is_valid(q)  # a NaN configuration used to pass the limit test and collide with nothing
    with pytest.raises(PlanError, match="joint values must be finite"):
        cc.check(q)
    with pytest.raises(PlanError, match="start configuration must be finite"):
        MotionPlanner(cc).plan(q, HOME_Q)
    with pytest.raises(PlanError, match="goal configuration must be finite"):
        MotionPlanner(cc).plan(HOME_Q, q)
    with pytest.raises(PlanError, match="target TCP pose must be finite"):
        ik.solve(np.array([0.5, 0.0, bad, *DOWN]), q_init=HOME_Q)
    with pytest.raises(PlanError, match="IK seed q_init must be finite"):
        ik.solve(np.array([0.5, 0.0, 0.3, *DOWN]), q_init=q)
    with pytest.raises(PlanError, match="target pose must be finite"):
        cc.set_target_pose(np.array([0.5, 0.0, bad, 1.0, 0.0, 0.0, 0.0]))
