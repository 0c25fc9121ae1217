"""Tests of plan.planner: planning around an obstacle, reproducibility, invalid start/goal, rejections."""

import numpy as np
import pytest

from plan.collision import CollisionChecker
from plan.ik import IKSolver
from plan.planner import MotionPlanner, PlanStatus, _segment_free, default_config, path_length
from plan.planning_scene import Box, PlanningScene
from rbcore.geometry import quat_from_two_vectors
from sim.grippers import gripper
from sim.robot import HOME_Q, JOINT_LIMITS

DOWN = quat_from_two_vectors(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))
WALL = Box("wall", (0.5, 0.0, 0.15), (0.2, 0.02, 0.15))


@pytest.fixture(scope="module")
def setup():
    cc = CollisionChecker(PlanningScene(boxes=(WALL,)))
    ik = IKSolver(gripper("i_shape"))
    qs = []
    for y in (-0.2, 0.2):  # either side of the wall, cup down, 10 cm above the table
        r = ik.solve(
            np.array([0.5, y, 0.1, *DOWN]),
            q_init=HOME_Q,
            rng=np.random.default_rng(0),
            free_yaw=True,
            accept=cc.is_valid,
        )
        assert r.converged
        qs.append(r.q)
    return cc, MotionPlanner(cc), qs[0], qs[1]


def test_plans_around_wall(setup):
    cc, planner, qa, qb = setup
    assert cc.first_invalid_on_segment(qa, qb, max_step=0.01) is not None  # the straight line hits the wall
    r = planner.plan(qa, qb, seed=1)
    assert r.status == PlanStatus.EXACT and r.success and r.reason == ""
    assert np.array_equal(r.path[0], qa) and np.array_equal(r.path[-1], qb)
    assert r.path.shape[1] == 7 and len(r.path) >= 3
    assert np.all(r.path >= JOINT_LIMITS[:, 0]) and np.all(r.path <= JOINT_LIMITS[:, 1])
    assert r.length == pytest.approx(path_length(r.path)) and r.length > np.linalg.norm(qb - qa)
    assert r.n_checks > 0 and 0 < r.planning_time < 10
    # Densely collision-free without margin, finer than the planner's own validation.
    assert cc.path_valid(r.path, max_step=0.0005, margin=0.0) is None


def test_reproducible(setup):
    _, planner, qa, qb = setup
    a = planner.plan(qa, qb, seed=7)
    b = planner.plan(qa, qb, seed=7)
    c = planner.plan(qb, qa, seed=7)
    assert a.success and b.success and c.success
    assert np.array_equal(a.path, b.path) and a.n_checks == b.n_checks
    paths = {planner.plan(qa, qb, seed=s).path.tobytes() for s in range(3)}
    assert len(paths) > 1  # the seed matters


def test_start_in_collision(setup):
    _, planner, qa, qb = setup
    folded = np.array([0.0, -np.pi / 4, 0.0, -3.0, 0.0, 0.3, np.pi / 4])
    r = planner.plan(folded, qb)
    assert r.status == PlanStatus.START_INVALID and r.path is None and r.length == 0.0
    assert "gripper/body / panda/link3_c0" in r.reason
    r = planner.plan(qa, folded)
    assert r.status == PlanStatus.GOAL_INVALID and "colliding pairs" in r.reason
    out = HOME_Q.copy()
    out[3] = 0.3
    r = planner.plan(out, qb)
    assert r.status == PlanStatus.START_INVALID and "joint4" in r.reason


def test_start_in_contact_is_allowed(setup):
    cc, planner, _, qb = setup
    ik = IKSolver(gripper("i_shape"))
    # Cup touching the table top: valid without margin, invalid with it; the query still plans.
    r = ik.solve(np.array([0.35, -0.25, 0.001, *DOWN]), q_init=HOME_Q, rng=np.random.default_rng(0), free_yaw=True)
    assert r.converged and cc.check(r.q, margin=0.0).valid and not cc.is_valid(r.q)
    res = planner.plan(r.q, qb, seed=0)
    assert res.success
    assert cc.path_valid(res.path, max_step=0.001, margin=0.0) is None


def test_no_exact_solution_is_rejected(setup):
    _, planner, qa, qb = setup
    r = planner.plan(qa, qb, seed=0, time_limit=1e-5)
    assert r.status in (PlanStatus.TIMEOUT, PlanStatus.APPROXIMATE_REJECTED)
    assert r.path is None and not r.success


def test_config_edge_resolution_is_used(setup):
    cc, _, qa, qb = setup
    coarse = default_config()
    coarse.edge_resolution = 0.02
    fine = MotionPlanner(cc)
    few = MotionPlanner(cc, coarse)
    assert few.plan(qa, qb, seed=2).n_checks < fine.plan(qa, qb, seed=2).n_checks


def test_free_straight_segment_is_taken_directly(setup):
    cc, planner, qa, _ = setup
    qc = qa + np.array([-0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # turn the base away from the wall
    assert cc.first_invalid_on_segment(qa, qc, max_step=0.002) is None
    r = planner.plan(qa, qc, seed=0)
    assert r.status == PlanStatus.EXACT and len(r.path) == 2
    no_direct = default_config()
    no_direct.try_direct = False
    assert MotionPlanner(cc, no_direct).plan(qa, qc, seed=0).status == PlanStatus.EXACT


def test_segment_samples_in_bisection_order():
    seen: list[float] = []

    def valid(q):
        seen.append(float(q[0]))
        return True

    assert _segment_free(np.zeros(7), np.full(7, 1.0), 0.1, valid)
    assert seen[0] == pytest.approx(0.5)  # the midpoint first
    assert sorted(seen) == pytest.approx([k / 10 for k in range(1, 10)])  # every inner sample once
    assert not _segment_free(np.zeros(7), np.full(7, 1.0), 0.1, lambda q: q[0] < 0.85)


def test_a_context_with_more_ik_restarts_keeps_only_the_plans_found():
    from plan import primitives

    ctx = primitives.MotionContext.for_scene(PlanningScene(boxes=(WALL,)), np.random.default_rng(0))
    ok = object()
    ctx.pick_cache.update({b"found": ok, b"failed": None})
    ctx.put_cache.update({b"found": ok, b"failed": None})
    ctx.axis_cache.update({b"found": True, b"failed": False})
    ctx.rrt_times.append(0.1)
    harder = ctx.with_restarts(32)
    assert harder.config.ik_restarts == 32 and ctx.config.ik_restarts == primitives.default_config().ik_restarts
    for cache in ("pick_cache", "put_cache", "axis_cache"):
        assert list(getattr(harder, cache)) == [b"found"], cache
        assert len(getattr(ctx, cache)) == 2, cache  # the first context's caches are untouched
    assert harder.checker is ctx.checker and harder.ik is ctx.ik and harder.rng is ctx.rng
    harder.rrt_times.append(0.2)
    assert ctx.rrt_times == [0.1, 0.2]  # one log of the RRT queries
