"""Tests of plan.ik: success rate on reachable poses, free yaw, joint limits, world models, determinism."""

import numpy as np
import pytest

from plan.ik import IKSolver
from rbcore.geometry import axis_angle_to_quat, quat_angle, quat_mul, quat_to_mat, rotate
from sim import scene
from sim.grippers import gripper
from sim.robot import HOME_Q, JOINT_LIMITS

I_SHAPE = gripper("i_shape")

POS_TOL = 1e-3
ROT_TOL = np.deg2rad(1.0)
SUCCESS_BAR = 0.99


@pytest.fixture(scope="module", params=["i_shape", "l_shape"])
def solver(request) -> IKSolver:
    return IKSolver(gripper(request.param))


def _random_targets(solver: IKSolver, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    qs = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n, 7))
    return np.array([solver.fk(q) for q in qs])


def _success_rate(solver: IKSolver, n: int) -> float:
    targets = _random_targets(solver, n, seed=123)
    rng = np.random.default_rng(0)
    ok = 0
    for T in targets:
        r = solver.solve(T, rng=rng)
        reached = solver.fk(r.q)
        truly = np.linalg.norm(reached[:3] - T[:3]) <= POS_TOL and quat_angle(reached[3:], T[3:]) <= ROT_TOL
        assert r.converged == truly, (r, T)
        ok += truly
    return ok / n


def test_random_reachable_poses(solver):
    assert _success_rate(solver, 200) >= SUCCESS_BAR


@pytest.mark.slow
def test_random_reachable_poses_1000(solver):
    assert _success_rate(solver, 1000) >= SUCCESS_BAR


def test_free_yaw_matches_axis_only(solver):
    rng = np.random.default_rng(1)
    targets = _random_targets(solver, 60, seed=7)
    ok = 0
    for T in targets:
        # Turn the target about its own z axis: a free-yaw solve must not care.
        yawed = T.copy()
        yawed[3:] = quat_mul(T[3:], axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi)))
        r = solver.solve(yawed, rng=rng, free_yaw=True)
        reached = solver.fk(r.q)
        z_err = np.arccos(np.clip(rotate(reached[3:], [0, 0, 1.0]) @ rotate(yawed[3:], [0, 0, 1.0]), -1, 1))
        if r.converged:
            assert np.linalg.norm(reached[:3] - yawed[:3]) <= POS_TOL
            assert z_err <= ROT_TOL
            assert abs(r.rot_error - z_err) < 1e-6
            ok += 1
    assert ok / len(targets) >= SUCCESS_BAR


def test_free_yaw_leaves_yaw_free():
    solver = IKSolver(I_SHAPE)
    T = solver.fk(HOME_Q)
    yawed = T.copy()
    yawed[3:] = quat_mul(T[3:], axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 1.0))
    r = solver.solve(yawed, q_init=HOME_Q, free_yaw=True, max_restarts=0)
    assert r.converged and r.restarts == 0
    # From HOME, already aligned: no motion needed, so the yaw stays HOME's, 1 rad away from the request.
    assert np.allclose(r.q, HOME_Q)
    assert quat_angle(solver.fk(r.q)[3:], yawed[3:]) == pytest.approx(1.0, abs=1e-6)


def test_joint_limits_respected():
    solver = IKSolver(I_SHAPE)
    rng = np.random.default_rng(2)
    targets = _random_targets(solver, 30, seed=9)
    far = np.array([2.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])  # out of reach
    for T in [*targets, far]:
        r = solver.solve(T, rng=rng, max_restarts=3)
        assert np.all(r.q >= JOINT_LIMITS[:, 0]) and np.all(r.q <= JOINT_LIMITS[:, 1])
    r = solver.solve(far, rng=rng, max_restarts=3)
    assert not r.converged and r.pos_error > 0.5 and r.restarts == 3
    # Seeds outside the limits are projected into them.
    r = solver.solve(targets[0], q_init=JOINT_LIMITS[:, 1] + 1.0, rng=rng)
    assert np.all(r.q <= JOINT_LIMITS[:, 1])


def test_targets_near_the_limits():
    solver = IKSolver(I_SHAPE)
    rng = np.random.default_rng(3)
    lo, hi = JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1]
    qs = np.where(rng.random((40, 7)) < 0.5, lo + 0.01, hi - 0.01)
    ok = sum(solver.solve(solver.fk(q), rng=rng).converged for q in qs)
    assert ok / len(qs) >= 0.95


def test_world_model_and_determinism():
    spec = scene.new_world_spec(gripper=I_SHAPE)
    slots = [scene.ObjectSlot("003_cracker_box", np.array([0.5, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0]))]
    scene.add_objects(spec, slots, I_SHAPE)
    world = scene.compile_world(spec, slots, I_SHAPE)
    world_solver = IKSolver(model=world.model)
    kin_solver = IKSolver(I_SHAPE)
    T = kin_solver.fk(np.array([0.3, 0.2, -0.1, -2.0, 0.1, 2.0, 0.5]))
    a = world_solver.solve(T, rng=np.random.default_rng(5))
    b = world_solver.solve(T, rng=np.random.default_rng(5))
    assert a.converged and np.array_equal(a.q, b.q)
    assert np.allclose(kin_solver.fk(a.q)[:3], T[:3], atol=POS_TOL)
    R_err = quat_to_mat(kin_solver.fk(a.q)[3:]).T @ quat_to_mat(T[3:])
    assert np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)) <= ROT_TOL


def test_accept_callback_forces_restarts():
    solver = IKSolver(I_SHAPE)
    T = solver.fk(HOME_Q)
    calls = []

    def reject_first(q):
        calls.append(q)
        return len(calls) > 1

    r = solver.solve(T, q_init=HOME_Q, rng=np.random.default_rng(0), accept=reject_first)
    assert r.converged and r.restarts >= 1 and len(calls) == 2


def test_needs_seed_or_rng():
    with pytest.raises(ValueError, match="rng"):
        IKSolver(I_SHAPE).solve(np.array([0.5, 0, 0.3, 1, 0, 0, 0.0]))
