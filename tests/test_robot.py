"""The Panda MJCF against the DH model, the grippers' TCPs, position servos and suction."""

import mujoco
import numpy as np
import pytest

from rbcore.errors import AssetError
from rbcore.geometry import pose_inv, pose_mul
from sim import grippers, robot, scene, suction

FK_TOL = 1e-6


@pytest.fixture(scope="module", params=sorted(grippers.GRIPPERS))
def robot_model(request):
    return request.param, robot.robot_spec(grippers.gripper(request.param)).compile()


def test_flange_matches_dh_at_home_and_random(robot_model):
    _, m = robot_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    qs = [robot.HOME_Q, *rng.uniform(robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1], (20, 7))]
    site = m.site("panda/flange").id
    for q in qs:
        d.qpos[robot.joint_qpos_adr(m)] = q
        mujoco.mj_kinematics(m, d)
        T = robot.dh_flange(q)
        np.testing.assert_allclose(d.site_xpos[site], T[:3, 3], atol=FK_TOL)
        R = d.site_xmat[site].reshape(3, 3)
        angle = np.arccos(np.clip((np.trace(R.T @ T[:3, :3]) - 1) / 2, -1, 1))
        assert angle < FK_TOL


def test_joint_limits_and_velocities_come_from_the_model(robot_model):
    _, m = robot_model
    ids = [m.joint(f"panda/joint{i + 1}").id for i in range(7)]
    np.testing.assert_allclose(m.jnt_range[ids], robot.JOINT_LIMITS)
    np.testing.assert_allclose(robot.max_velocity(m), [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(m.numeric("panda/home").data, robot.HOME_Q)


def test_tcp_offsets(robot_model):
    name, m = robot_model
    d = mujoco.MjData(m)
    d.qpos[:7] = 0.0
    mujoco.mj_kinematics(m, d)
    flange = m.site("panda/flange").id
    tcp = m.site("gripper/tcp").id
    R = d.site_xmat[flange].reshape(3, 3)
    offset = R.T @ (d.site_xpos[tcp] - d.site_xpos[flange])
    expected = {"i_shape": [0.0, 0.0, 0.134], "l_shape": [0.072, 0.0, 0.0865]}[name]
    np.testing.assert_allclose(offset, expected, atol=1e-9)
    # The suction axis (tcp z) is parallel to the flange axis for both grippers.
    np.testing.assert_allclose(d.site_xmat[tcp].reshape(3, 3)[:, 2], R[:, 2], atol=1e-9)


def test_unknown_gripper_lists_the_valid_ones():
    with pytest.raises(AssetError, match="unknown gripper 'y_shape'; known: i_shape, l_shape"):
        grippers.gripper("y_shape")
    with pytest.raises(AssetError, match="unknown gripper 'y_shape'; known: i_shape, l_shape"):
        grippers.as_gripper("y_shape")


def test_a_gripper_spec_passes_through_and_a_name_resolves_to_the_registrys():
    spec = grippers.gripper("l_shape")
    assert grippers.as_gripper(spec) is spec and grippers.as_gripper("l_shape") is spec
    assert (spec.name, spec.mjcf) == ("l_shape", "gripper_l.xml")
    assert grippers.DEFAULT_GRIPPER in grippers.GRIPPERS
    own = grippers.GripperSpec("l_copy", spec.mjcf, "a spec made by hand, not in the registry")
    assert grippers.as_gripper(own) is own
    assert robot.robot_spec(own).modelname == "panda_l_copy"


def test_collision_bits_never_test_robot_robot_or_static_static():
    def collide(a, b):
        return bool((a[0] & b[1]) or (b[0] & a[1]))

    assert not collide(robot.ROBOT_BITS, robot.ROBOT_BITS)
    assert not collide(robot.STATIC_BITS, robot.STATIC_BITS)
    assert collide(robot.ROBOT_BITS, robot.OBJECT_BITS)
    assert collide(robot.ROBOT_BITS, robot.STATIC_BITS)
    assert collide(robot.OBJECT_BITS, robot.STATIC_BITS)
    assert collide(robot.OBJECT_BITS, robot.OBJECT_BITS)


def _grasp_world(gripper: str, gap: float):
    """A sugar box on the table right under the cup (cup pointing down), ``gap`` metres below the tip."""
    from sim import objects

    g = grippers.gripper(gripper)
    q0 = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 1.5, np.pi / 4])
    m0 = robot.robot_spec(g).compile()
    d0 = mujoco.MjData(m0)
    d0.qpos[:7] = q0
    mujoco.mj_kinematics(m0, d0)
    tcp = d0.site_xpos[m0.site("gripper/tcp").id].copy()
    top = objects.load("004_sugar_box").aabb_max[2]
    pose = np.array([tcp[0], tcp[1], tcp[2] - top - gap, 1.0, 0.0, 0.0, 0.0])
    spec = scene.new_world_spec(gripper=g)
    slots = [scene.ObjectSlot("004_sugar_box", pose)]
    scene.add_objects(spec, slots, g)
    w = scene.compile_world(spec, slots, g)
    m = w.model
    d = mujoco.MjData(m)
    pos_ids, _ = robot.actuator_ids(m)
    d.qpos[robot.joint_qpos_adr(m)] = q0
    d.ctrl[pos_ids] = q0
    w.set_object_poses(d, pose[None])
    mujoco.mj_forward(m, d)
    return w, m, d, q0


def _relative(m, d, w):
    g = m.body("gripper/base").id
    b = w.object_bodies[0]
    return pose_mul(pose_inv(np.r_[d.xpos[g], d.xquat[g]]), np.r_[d.xpos[b], d.xquat[b]])


@pytest.mark.parametrize("gripper", sorted(grippers.GRIPPERS))
def test_held_object_follows_a_fast_move_and_falls_when_released(gripper):
    w, m, d, q0 = _grasp_world(gripper, gap=-0.0005)  # 0.5 mm into the cup: in contact
    s = suction.Suction(w)
    assert s.grasp(m, d) == 0
    r0 = _relative(m, d, w)
    qadr = robot.joint_qpos_adr(m)
    pos_ids, vel_ids = robot.actuator_ids(m)
    tcp = m.site("gripper/tcp").id
    T, peak = 1.5, 1.7  # joint 1 swings with a sine velocity profile peaking at 1.7 rad/s
    steps = int(T / m.opt.timestep)
    worst, fastest, tracking = 0.0, 0.0, 0.0
    prev = d.site_xpos[tcp].copy()
    for k in range(steps):
        t = k * m.opt.timestep
        q_des = q0.copy()
        q_des[0] += peak * T / np.pi * (1 - np.cos(np.pi * t / T))
        qd_des = np.zeros(7)
        qd_des[0] = peak * np.sin(np.pi * t / T)
        d.ctrl[pos_ids], d.ctrl[vel_ids] = q_des, qd_des
        mujoco.mj_step(m, d)
        worst = max(worst, float(np.linalg.norm(_relative(m, d, w)[:3] - r0[:3])))
        fastest = max(fastest, float(np.linalg.norm(d.site_xpos[tcp] - prev)) / m.opt.timestep)
        tracking = max(tracking, float(np.abs(d.qpos[qadr] - q_des).max()))
        prev = d.site_xpos[tcp].copy()
    assert fastest > 1.0, f"the move must reach 1 m/s, reached {fastest:.2f} m/s"
    assert worst < 1e-3, f"held object slipped {worst * 1e3:.2f} mm"
    assert tracking < 0.01, f"servo tracking error {tracking:.4f} rad"
    assert s.release(d) == 0
    z0 = d.xpos[w.object_bodies[0], 2]
    mujoco.mj_step(m, d, nstep=100)
    assert z0 - d.xpos[w.object_bodies[0], 2] > 0.02, "the released object must fall"


def test_letting_go_takes_the_cup_out_of_contact_until_the_gripper_has_moved_away():
    w, m, d, _ = _grasp_world("i_shape", gap=-0.0005)  # 0.5 mm into the cup: in contact
    s = suction.Suction(w)
    assert s.grasp(m, d) == 0
    saved = m.geom_contype[s.cup_geom], m.geom_conaffinity[s.cup_geom]
    with s.letting_go(d) as idx:
        assert idx == 0 and s.held is None and not d.eq_active[w.weld_ids].any()
        mujoco.mj_forward(m, d)
        assert not any(s.cup_geom in (c.geom1, c.geom2) for c in d.contact[: d.ncon])  # 0.5 mm deep, untouched
    assert (m.geom_contype[s.cup_geom], m.geom_conaffinity[s.cup_geom]) == saved
    mujoco.mj_forward(m, d)
    assert s.touching(d) == 0  # contacts back


def test_suction_without_contact_holds_nothing():
    w, m, d, _ = _grasp_world("i_shape", gap=0.01)  # 1 cm below the cup
    s = suction.Suction(w)
    assert s.grasp(m, d) is None
    assert s.held is None
    assert not d.eq_active[w.weld_ids].any()
