"""Tests of plan.execute: speed limits of the time parametrisation, consistency, and tracking on the sim Panda."""

import mujoco
import numpy as np
import pytest

from plan.execute import default_config, execute, joint_speed_limits, model_speed_limits, time_parametrize
from sim import scene
from sim.grippers import gripper
from sim.robot import HOME_Q, JOINT_LIMITS, joint_qpos_adr


def _random_path(rng: np.random.Generator, k: int) -> np.ndarray:
    lo, hi = JOINT_LIMITS[:, 0] + 0.2, JOINT_LIMITS[:, 1] - 0.2
    steps = rng.normal(scale=rng.choice([0.02, 0.3]), size=(k - 1, 7))
    return np.clip(np.vstack([HOME_Q, HOME_Q + np.cumsum(steps, axis=0)]), lo, hi)


@pytest.mark.parametrize("seed", range(6))
def test_speed_limits_and_consistency(seed):
    rng = np.random.default_rng(seed)
    path = _random_path(rng, int(rng.integers(2, 15)))
    traj = time_parametrize(path)
    caps = joint_speed_limits()
    assert np.all(caps <= 1.2 + 1e-12)
    t = np.linspace(0.0, traj.duration, 4000)
    q = np.array([traj.sample(x)[0] for x in t])
    qd = np.array([traj.sample(x)[1] for x in t])
    assert np.all(np.abs(qd) <= caps + 1e-9)
    assert np.allclose(q[0], path[0]) and np.allclose(q[-1], path[-1])
    assert np.allclose(qd[0], 0.0) and np.allclose(qd[-1], 0.0)
    # The velocity is the derivative of the position (away from corners, where it may jump a little).
    num = np.gradient(q, t, axis=0)
    assert np.median(np.abs(num - qd)) < 1e-3
    # Every waypoint is passed at its time.
    for w, tw in zip(traj.waypoints, traj.times, strict=True):
        assert np.allclose(traj.sample(tw)[0], w, atol=1e-9)
    assert traj.length == pytest.approx(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def test_straight_waypoints_are_not_stops():
    line = np.linspace(HOME_Q, HOME_Q + 0.5, 11)
    traj = time_parametrize(line)
    assert np.all(traj.speeds[1:-1] > 0.5)  # passed at speed
    corner = HOME_Q + np.array([[0.0] * 7, [0.5, 0, 0, 0, 0, 0, 0], [0.5, 0.5, 0, 0, 0, 0, 0]])
    assert time_parametrize(corner).speeds[1] <= default_config().corner_dv  # a right angle is slow


def test_single_waypoint():
    traj = time_parametrize(HOME_Q[None])
    assert traj.duration == 0.0 and np.array_equal(traj.sample(1.0)[0], HOME_Q)
    with pytest.raises(ValueError):
        time_parametrize(np.zeros((3, 6)))


@pytest.fixture(scope="module")
def robot_world():
    spec = scene.new_world_spec(gripper=gripper("i_shape"))
    return scene.compile_world(spec, [], gripper("i_shape"))


def test_tracking_on_sim(robot_world):
    m = robot_world.model
    d = mujoco.MjData(m)
    adr = joint_qpos_adr(m)
    d.qpos[adr] = HOME_Q
    mujoco.mj_forward(m, d)
    path = HOME_Q + np.array([[0.0] * 7, [0.6, 0.3, -0.4, 0.5, 0.7, -0.4, 1.2], [-0.5, 0.2, 0.3, 0.3, 0, 0.5, 0]])
    traj = time_parametrize(path, max_velocity=None)
    assert np.all(model_speed_limits(m) == joint_speed_limits())
    r = execute(m, d, traj)
    assert r.max_tracking_error < 0.01
    assert r.final_error < default_config().hold_tol + 1e-12
    assert traj.duration <= r.duration <= traj.duration + default_config().hold_max + 0.01
    assert np.max(np.abs(d.qpos[adr] - path[-1])) < 0.005


def test_until_stops_early(robot_world):
    m = robot_world.model
    d = mujoco.MjData(m)
    d.qpos[joint_qpos_adr(m)] = HOME_Q
    mujoco.mj_forward(m, d)
    traj = time_parametrize(np.array([HOME_Q, HOME_Q + 0.8]))
    r = execute(m, d, traj, until=lambda m_, d_: d_.time > 0.3)
    assert r.stopped and r.duration < traj.duration


def test_contact_monitor_counts_robot_contacts_but_not_the_suction_cups(task_scene):
    import mujoco

    from plan.execute import ContactMonitor
    from plan.ik import IKSolver
    from sim.robot import HOME_Q, joint_qpos_adr

    ts = task_scene
    m, d = ts.world.model, ts.new_data()
    T = IKSolver(ts.gripper).fk(HOME_Q)
    monitor = ContactMonitor(m, ts.world.object_geoms[ts.target])
    others = [i for i in range(ts.world.n_objects) if i != ts.target]

    from sim import objects

    def put(instance: int) -> None:
        """The instance's centroid 1 cm under the cup tip, every other object far away."""
        poses = ts.world.object_poses(d)
        for i in range(ts.world.n_objects):
            poses[i, :3] = (5.0 + i, 5.0, 0.5)
        centroid = objects.load(ts.world.object_classes[instance]).points().mean(axis=0)
        poses[instance, 3:] = (1.0, 0.0, 0.0, 0.0)
        poses[instance, :3] = T[:3] - centroid + np.array([0.0, 0.0, -0.01])
        ts.world.set_object_poses(d, poses)
        d.qpos[joint_qpos_adr(m)] = HOME_Q
        mujoco.mj_forward(m, d)
        geoms = set(ts.world.object_geoms[instance].tolist())
        touching = [tuple(g) for g in d.contact.geom[: d.ncon] if geoms & set(g.tolist())]
        assert touching, "the object must touch the gripper for this test to mean anything"

    put(ts.target)
    monitor(m, d)
    assert monitor.steps == 0 and monitor.pairs == {}  # the gripper touching the target is the suction contact
    put(others[0])
    monitor(m, d)
    assert monitor.steps == 1 and monitor.pairs
    assert all(a.startswith(("panda/", "gripper/")) or b.startswith(("panda/", "gripper/")) for a, b in monitor.pairs)
    assert "steps" in monitor.summary()
