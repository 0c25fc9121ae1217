"""Joint-space motion planning: OMPL RRT-Connect on a :class:`plan.collision.CollisionChecker`.

One query (:meth:`MotionPlanner.plan`):

1. Start and goal are checked (joint limits, collisions without margin); a failure names the colliding pairs.
2. OMPL's seed is set (before any OMPL object of the query exists, so the query is reproducible), and
   RRT-Connect searches the 7-D box of the Panda limits. States are checked with the checker's margin
   (a few mm), except within ``endpoint_relax`` rad (infinity norm) of the start or goal, where the margin
   is 0 so that queries may start or end in contact; edges are checked by OMPL's discrete motion validator
   every ``edge_resolution`` x (the space's extent). Only EXACT solutions are accepted
   (``bool(status)`` is also True for approximate ones).
3. Fixed-work shortcutting: ``shortcut_rounds`` rounds of ``ropeShortcutPath`` + ``reduceVertices`` (not the
   time-bounded ``simplifySolution``), on the same validity and edge checks, driven by OMPL's seeded RNG.
4. Dense validation of the final path at margin 0, every ``dense_step`` rad (infinity norm); if the shortcut
   path fails it, the unshortened path is tried, then the query fails with ``dense_invalid``.
"""

from __future__ import annotations

import enum
import time
from typing import Any, NamedTuple

import numpy as np
from ml_collections import ConfigDict
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from plan.collision import CollisionChecker, CollisionReport
from rbcore.errors import require_finite
from sim.robot import JOINT_LIMITS, N_JOINTS

ou.setLogLevel(ou.LOG_WARN)


def default_config() -> ConfigDict:
    """Planner settings."""
    c = ConfigDict()
    c.time_limit = 10.0  # s, RRT-Connect search
    c.edge_resolution = 0.002  # fraction of the space's extent (setLongestValidSegmentFraction)
    c.range = 0.0  # RRT-Connect step; 0 = OMPL's default (a fraction of the extent)
    c.endpoint_relax = 0.05  # rad (infinity norm) around start/goal checked without margin
    c.shortcut_rounds = 3
    c.dense_step = 0.002  # rad, infinity norm
    c.dense_margin = 0.0  # m
    c.try_direct = True  # first test the straight joint-space segment (bisection order, dense_step); keep it if free
    return c


class PlanStatus(enum.StrEnum):
    """Outcome of a query."""

    EXACT = "exact"
    START_INVALID = "start_invalid"
    GOAL_INVALID = "goal_invalid"
    TIMEOUT = "timeout"
    APPROXIMATE_REJECTED = "approximate_rejected"
    DENSE_INVALID = "dense_invalid"
    FAILED = "failed"


class PlanResult(NamedTuple):
    """The outcome of one query.

    Attributes:
      path: (k, 7) joint waypoints from start to goal (straight segments between them), or None.
      status: :class:`PlanStatus` (a ``str``: ``"exact"``, ``"start_invalid"``, ...).
      reason: Human-readable detail (colliding pairs, joints out of limits, OMPL status).
      planning_time: Wall-clock seconds of the whole query (checks, search, shortcutting, validation).
      n_checks: Collision checks done by the query.
      length: Sum over segments of |dq| (Euclidean, rad); 0 without a path.
    """

    path: np.ndarray | None
    status: PlanStatus
    reason: str
    planning_time: float
    n_checks: int
    length: float

    @property
    def success(self) -> bool:
        """Whether a path was found."""
        return self.status is PlanStatus.EXACT


def path_length(path: np.ndarray) -> float:
    """Sum of the Euclidean joint-space lengths of the segments of a path (k, 7) (rad)."""
    path = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def _describe(what: str, r: CollisionReport) -> str:
    parts = []
    if r.out_of_limits:
        parts.append("joints out of limits: " + ", ".join(f"joint{i + 1}" for i in r.out_of_limits))
    if r.pairs:
        parts.append("colliding pairs: " + ", ".join(f"{a} / {b}" for a, b in r.pairs))
    return f"{what} is invalid ({'; '.join(parts)})"


def _seed_ompl(seed: int) -> None:
    """Seeds OMPL's global seed generator (OMPL logs an error when reseeding; it still reseeds)."""
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) % 2_147_483_646 + 1)  # OMPL ignores 0
    finally:
        ou.setLogLevel(level)


class MotionPlanner:
    """RRT-Connect queries on one collision checker (whose scene, held object and margin apply).

    Args:
      checker: The collision checker (the planner reads and counts its checks).
      config: :func:`default_config` if None.
    """

    def __init__(self, checker: CollisionChecker, config: ConfigDict | None = None):
        self.checker = checker
        self.config = config or default_config()
        self._edge_si: tuple[Any, Any] | None = None

    def _space_information(self, valid):
        c = self.config
        space = ob.RealVectorStateSpace(N_JOINTS)
        bounds = ob.RealVectorBounds(N_JOINTS)
        for i, (lo, hi) in enumerate(JOINT_LIMITS):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        space.setBounds(bounds)
        space.setLongestValidSegmentFraction(c.edge_resolution)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(valid)
        si.setup()
        return space, si

    def edge_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """Whether the planner's edge check (OMPL's discrete validator, checker margin) accepts q0 -> q1."""
        if self._edge_si is None:
            checker = self.checker
            self._edge_si = self._space_information(
                lambda state: checker.is_valid_unbounded(np.array([state[i] for i in range(N_JOINTS)]))
            )
        space, si = self._edge_si
        s0, s1 = space.allocState(), space.allocState()
        for i in range(N_JOINTS):
            s0[i], s1[i] = float(q0[i]), float(q1[i])
        return bool(si.checkMotion(s0, s1))

    def _validity(self, q_start: np.ndarray, q_goal: np.ndarray):
        """The query's validity test of a configuration (7,): checker margin, none near the start and goal."""
        checker = self.checker
        relax = self.config.endpoint_relax

        def valid(q: np.ndarray) -> bool:
            if min(np.max(np.abs(q - q_start)), np.max(np.abs(q - q_goal))) <= relax:
                return checker.is_valid_unbounded(q, 0.0)
            return checker.is_valid_unbounded(q)

        return valid

    def _setup(self, q_start: np.ndarray, q_goal: np.ndarray, valid_q):
        c = self.config

        def valid(state) -> bool:
            return valid_q(np.array([state[i] for i in range(N_JOINTS)]))

        space, si = self._space_information(valid)
        start, goal = space.allocState(), space.allocState()
        for i in range(N_JOINTS):
            start[i] = float(q_start[i])
            goal[i] = float(q_goal[i])
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(start, goal)
        planner = og.RRTConnect(si)
        if c.range > 0:
            planner.setRange(c.range)
        planner.setProblemDefinition(pdef)
        planner.setup()
        return space, si, pdef, planner

    def plan(
        self, q_start: np.ndarray, q_goal: np.ndarray, seed: int = 0, time_limit: float | None = None
    ) -> PlanResult:
        """Plans a collision-free joint path from q_start (7,) to q_goal (7,).

        Args:
          q_start: Start configuration.
          q_goal: Goal configuration.
          seed: OMPL seed; the same seed (and scene) gives the same path.
          time_limit: Search limit in seconds (``config.time_limit`` if None).
        """
        t0 = time.perf_counter()
        n0 = self.checker.n_checks
        c = self.config
        q_start = np.asarray(q_start, dtype=float)
        q_goal = np.asarray(q_goal, dtype=float)
        for q in (q_start, q_goal):
            if q.shape != (N_JOINTS,):
                raise ValueError(f"configurations must have shape (7,), got {q.shape}")
        require_finite("the start configuration", q_start)
        require_finite("the goal configuration", q_goal)

        def done(status: PlanStatus, reason: str, path: np.ndarray | None = None) -> PlanResult:
            return PlanResult(
                path=path,
                status=status,
                reason=reason,
                planning_time=time.perf_counter() - t0,
                n_checks=self.checker.n_checks - n0,
                length=path_length(path) if path is not None else 0.0,
            )

        for what, q, status in (
            ("start", q_start, PlanStatus.START_INVALID),
            ("goal", q_goal, PlanStatus.GOAL_INVALID),
        ):
            report = self.checker.check(q, margin=0.0)
            if not report.valid:
                return done(status, _describe(what, report))

        valid_q = self._validity(q_start, q_goal)
        if c.try_direct and _segment_free(q_start, q_goal, c.dense_step, valid_q):
            return done(PlanStatus.EXACT, "", np.stack([q_start, q_goal]))
        _seed_ompl(seed)
        _, si, pdef, planner = self._setup(q_start, q_goal, valid_q)
        solved = planner.solve(float(c.time_limit if time_limit is None else time_limit))
        kind = solved.getStatus()
        if kind != ob.PlannerStatus.EXACT_SOLUTION or not pdef.hasExactSolution():
            if kind == ob.PlannerStatus.APPROXIMATE_SOLUTION:
                return done(PlanStatus.APPROXIMATE_REJECTED, "RRT-Connect found only an approximate solution")
            if kind == ob.PlannerStatus.TIMEOUT:
                return done(PlanStatus.TIMEOUT, f"no solution within {time_limit or c.time_limit} s")
            return done(PlanStatus.FAILED, f"OMPL status: {kind}")
        path = pdef.getSolutionPath()
        raw = _to_array(path)
        simplifier = og.PathSimplifier(si)
        for _ in range(c.shortcut_rounds):
            simplifier.ropeShortcutPath(path)
            simplifier.reduceVertices(path)
        short = _to_array(path)
        # Shortcutting keeps the end states, but make them exactly the requested ones.
        for candidate in (short, raw):
            candidate[0], candidate[-1] = q_start, q_goal
            if self.checker.path_valid(candidate, c.dense_step, c.dense_margin) is None:
                return done(PlanStatus.EXACT, "", candidate)
        return done(PlanStatus.DENSE_INVALID, "the path collides between the edge checks' samples")


def _segment_free(q0: np.ndarray, q1: np.ndarray, step: float, valid) -> bool:
    """Whether ``valid`` accepts every configuration on q0 -> q1 at ``step`` (rad, infinity norm).

    Samples are tested in bisection order (midpoint first), so a blocked segment usually fails within a few checks.
    """
    n = max(1, int(np.ceil(float(np.max(np.abs(q1 - q0))) / step)))
    order: list[int] = []
    queue = [(0, n)]
    while queue:
        lo, hi = queue.pop(0)
        if hi - lo < 2:
            continue
        mid = (lo + hi) // 2
        order.append(mid)
        queue += [(lo, mid), (mid, hi)]
    return all(valid(q0 + (q1 - q0) * (k / n)) for k in order)


def _to_array(path: og.PathGeometric) -> np.ndarray:
    """Waypoints (k, 7) of an OMPL geometric path."""
    return np.array([[path.getState(k)[i] for i in range(N_JOINTS)] for k in range(path.getStateCount())])
