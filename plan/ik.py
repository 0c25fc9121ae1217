"""Inverse kinematics of the suction TCP (site ``gripper/tcp``) on MuJoCo Jacobians.

Levenberg-Marquardt with Sugihara's adaptive damping (``lambda = E + w_bar``, E the squared task error),
times a classic LM factor that grows on rejected steps: far from the target the step is short and well
conditioned, near it the method becomes Gauss-Newton and converges fast. Joint limits: a joint at a limit
that the step would push further out is frozen and the step re-solved without it (an active set), then the
iterate is clipped into the limits. An attempt that stalls is restarted from a uniform random configuration
drawn from the caller's ``np.random.Generator``.

With ``free_yaw`` only the direction of the TCP z axis (the suction axis) is constrained: the rotation error
is the rotation taking the current z axis onto the target's, and the rotational Jacobian rows are projected
onto the plane normal to the current z axis (rotation about z does not change the error), 3 + 2 task DOF.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import require_finite
from rbcore.geometry import quat_to_mat
from sim.grippers import DEFAULT_GRIPPER, GRIPPERS, GripperSpec
from sim.robot import JOINT_LIMITS, N_JOINTS, joint_dof_adr, joint_qpos_adr, robot_spec

TCP_SITE = "gripper/tcp"


def default_config() -> ConfigDict:
    """IK tolerances and effort."""
    c = ConfigDict()
    c.pos_tol = 1e-3  # m
    c.rot_tol = float(np.deg2rad(1.0))  # rad
    c.max_iterations = 60  # per attempt
    c.max_restarts = 30
    c.damping = 1e-4  # w_bar of the adaptive damping
    c.max_step = 0.4  # rad, largest joint change per iteration (infinity norm)
    c.stall_ratio = 0.999  # an iteration that does not shrink the error below this ratio counts as stalled
    c.max_stalls = 6  # stalled iterations in a row before a restart
    return c


class IKResult(NamedTuple):
    """The outcome of one IK solve.

    Attributes:
      q: (7,) joint angles (the best found, within the limits, even when not converged).
      converged: Within both tolerances (and accepted by the caller's test, if any).
      pos_error: TCP position error (m).
      rot_error: TCP orientation error (rad); with free yaw, the angle between the z axes.
      iterations: Iterations over all attempts.
      restarts: Attempts after the first.
    """

    q: np.ndarray
    converged: bool
    pos_error: float
    rot_error: float
    iterations: int
    restarts: int


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3, 3)."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).ravel())
    w, v = quat[0], quat[1:]
    if w < 0:
        w, v = -w, -v
    s = np.linalg.norm(v)
    if s < 1e-12:
        return 2.0 * v
    return v * (2.0 * np.arctan2(s, w) / s)


class IKSolver:
    """IK of the TCP of one gripper on a MuJoCo model.

    Args:
      gripper: Gripper variant; used to build a kinematics-only robot model when ``model`` is None.
      model: An existing model holding the robot (e.g. a world); the solver uses its own MjData, with the
        other joints at their qpos0.
      config: :func:`default_config` if None.
    """

    def __init__(
        self,
        gripper: GripperSpec = GRIPPERS[DEFAULT_GRIPPER],
        model: mujoco.MjModel | None = None,
        config: ConfigDict | None = None,
    ):
        self.config = config or default_config()
        self.model = model if model is not None else robot_spec(gripper).compile()
        self.data = mujoco.MjData(self.model)
        self._qadr = joint_qpos_adr(self.model)
        self._dadr = joint_dof_adr(self.model)
        self._site = self.model.site(TCP_SITE).id
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))
        self._lo = JOINT_LIMITS[:, 0].copy()
        self._hi = JOINT_LIMITS[:, 1].copy()
        self._free = np.ones(N_JOINTS)
        self._dq = np.zeros(N_JOINTS)
        self._J = np.zeros((6, N_JOINTS))

    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        d.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self._site].copy(), d.site_xmat[self._site].reshape(3, 3).copy()

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(7,) world pose of the TCP at joint angles q (7,)."""
        p, R = self._fk(np.asarray(q, dtype=float))
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, R.ravel())
        return np.concatenate([p, quat if quat[0] >= 0 else -quat])

    def _jacobian(self) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._site)
        return self._jacp[:, self._dadr], self._jacr[:, self._dadr]

    def _error(self, p, R, p_t, R_t, free_yaw: bool) -> tuple[np.ndarray, float, float]:
        # On Python floats: numpy's cross and norm cost more than the arithmetic on 3-vectors (called per iteration).
        ex, ey, ez = (p_t - p).tolist()
        pe = math.sqrt(ex * ex + ey * ey + ez * ez)
        if free_yaw:
            z0, z1, z2 = R[:, 2].tolist()
            t0, t1, t2 = R_t[:, 2].tolist()
            r0, r1, r2 = z1 * t2 - z2 * t1, z2 * t0 - z0 * t2, z0 * t1 - z1 * t0  # z x z_t
            s, c = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2), z0 * t0 + z1 * t1 + z2 * t2
            angle = math.atan2(s, c)
            if s > 1e-12:
                k = angle / s
                r0, r1, r2 = r0 * k, r1 * k, r2 * k
            elif c > 0:
                r0 = r1 = r2 = 0.0
            else:  # antiparallel: any axis normal to z, turned by pi
                e_r = np.cross(R[:, 2], [1.0, 0.0, 0.0] if abs(z0) < 0.9 else [0.0, 1.0, 0.0])
                r0, r1, r2 = (e_r * (np.pi / np.linalg.norm(e_r))).tolist()
            return np.array([ex, ey, ez, r0, r1, r2]), pe, angle
        e_r = _rotvec(R_t @ R.T)
        return np.array([ex, ey, ez, *e_r.tolist()]), pe, float(np.linalg.norm(e_r))

    def _step(self, J: np.ndarray, e: np.ndarray, q: np.ndarray, lam: float) -> np.ndarray:
        """Damped step; joints at a limit that the step pushes outward are frozen and the step re-solved."""
        free = self._free
        free[:] = 1.0
        dq = self._dq
        for _ in range(3):
            Jf = J * free
            A = Jf.T @ Jf
            A.flat[:: N_JOINTS + 1] += lam
            mujoco.mju_cholFactor(A, 0.0)
            mujoco.mju_cholSolve(dq, A, Jf.T @ e)
            blocked = ((q <= self._lo) & (dq < 0)) | ((q >= self._hi) & (dq > 0))
            blocked &= free > 0
            if not blocked.any():
                break
            free[blocked] = 0.0
        return dq.copy()

    def _attempt(self, q, p_t, R_t, free_yaw, budget):
        """One LM descent from q; returns (q_best, pos_err, rot_err, iterations)."""
        c = self.config  # read once: ConfigDict lookups are slow in this loop
        pos_tol, rot_tol, damping = c.pos_tol, c.rot_tol, c.damping
        max_step, stall_ratio, max_stalls = c.max_step, c.stall_ratio, c.max_stalls
        lo, hi, J = self._lo, self._hi, self._J
        q = np.clip(q, lo, hi)
        p, R = self._fk(q)
        e, pe, re = self._error(p, R, p_t, R_t, free_yaw)
        E = float(e @ e)
        stalls = 0
        it = 0
        boost = 1.0  # grows on rejected steps (classic LM), on top of the adaptive damping
        while it < budget:
            if pe <= pos_tol and re <= rot_tol:
                break
            it += 1
            Jp, Jr = self._jacobian()
            J[:3] = Jp
            if free_yaw:
                z = R[:, 2]
                J[3:] = Jr - np.outer(z, z @ Jr)
            else:
                J[3:] = Jr
            dq = self._step(J, e, q, boost * (E + damping))
            step = float(np.abs(dq).max())
            if step > max_step:
                dq *= max_step / step
            q_new = np.minimum(np.maximum(q + dq, lo), hi)
            p, R = self._fk(q_new)
            e_new, pe_new, re_new = self._error(p, R, p_t, R_t, free_yaw)
            E_new = float(e_new @ e_new)
            stalls = stalls + 1 if E_new > stall_ratio * E else 0
            if E_new < E:
                q, e, pe, re, E = q_new, e_new, pe_new, re_new, E_new
                boost = max(1.0, boost * 0.1)
            else:
                boost *= 10.0
                p, R = self._fk(q)  # keep the data consistent with q for the next Jacobian
            if stalls >= max_stalls:
                break
        return q, pe, re, it

    def solve(
        self,
        T_world_tcp: np.ndarray,
        q_init: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        free_yaw: bool = False,
        max_restarts: int | None = None,
        accept: Callable[[np.ndarray], bool] | None = None,
    ) -> IKResult:
        """Joint angles placing the TCP at a pose.

        Args:
          T_world_tcp: (7,) target pose of ``gripper/tcp`` in the model's world frame.
          q_init: (7,) first seed; without it the first seed is random (needs ``rng``).
          rng: Draws the restart seeds; required when restarts (or a random first seed) are needed.
          free_yaw: Constrain only the direction of the TCP z axis (rotation about it is free).
          max_restarts: Attempts after the first (``config.max_restarts`` if None).
          accept: Optional test of a converged solution (e.g. collision-free); rejection triggers a restart.

        Returns:
          The first converged (and accepted) solution, else the best attempt (smallest error) with
          ``converged=False``.
        """
        T = np.asarray(T_world_tcp, dtype=float)
        if T.shape != (7,):
            raise ValueError(f"T_world_tcp must have shape (7,), got {T.shape}")
        require_finite("the target TCP pose", T)
        if q_init is not None:
            require_finite("the IK seed q_init", q_init)
        c = self.config
        restarts_allowed = c.max_restarts if max_restarts is None else int(max_restarts)
        p_t, R_t = T[:3], quat_to_mat(T[3:] / np.linalg.norm(T[3:]))
        if q_init is None and rng is None:
            raise ValueError("solve needs q_init or an rng (np.random.Generator) for its first seed")
        best: tuple[float, np.ndarray, float, float] | None = None
        total_it = 0
        for attempt in range(restarts_allowed + 1):
            if attempt == 0 and q_init is not None:
                seed = np.asarray(q_init, dtype=float)
            elif rng is None:
                break
            else:
                seed = rng.uniform(self._lo, self._hi)
            q, pe, re, it = self._attempt(seed, p_t, R_t, free_yaw, c.max_iterations)
            total_it += it
            ok = pe <= c.pos_tol and re <= c.rot_tol
            if ok and (accept is None or accept(q.copy())):
                return IKResult(q.copy(), True, pe, re, total_it, attempt)
            score = pe / c.pos_tol + re / c.rot_tol + (1e3 if ok else 0.0)
            if best is None or score < best[0]:
                best = (score, q.copy(), pe, re)
        assert best is not None
        return IKResult(best[1], False, best[2], best[3], total_it, attempt)
