"""Time parametrisation of joint paths and their execution on the simulated Panda's servos.

A path (k, 7) of straight joint-space segments is parametrised by its Euclidean arc length ``s`` (rad, so the
total is the trajectory length sum |dq|). On each segment the path speed ``ds/dt`` is capped so that every joint
stays within ``min(max_speed, joint velocity limit)``; at an interior waypoint the speed is capped so that the
jump of the joint-velocity vector across the corner stays below ``corner_dv`` (a straight-through waypoint is
passed at full speed, a sharp corner is passed slowly or at rest); the path starts and ends at rest. A forward
and a backward pass with the path acceleration ``accel`` then give trapezoidal speed profiles per segment.

:func:`execute` streams the trajectory to the position servos (``ctrl[pos] = q(t)``) with velocity
feed-forward (``ctrl[vel] = qd(t)``), one MuJoCo step at a time, then holds the last waypoint until the arm
has converged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np
from ml_collections import ConfigDict

from plan.self_collision_pairs import gripper_target_contacts, is_gripper_geom, is_robot_geom
from sim.robot import N_JOINTS, actuator_ids, joint_dof_adr, joint_qpos_adr
from sim.robot import max_velocity as model_max_velocity

PANDA_MAX_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


def default_config() -> ConfigDict:
    """Speed limits of the time parametrisation and the executor's settle test."""
    c = ConfigDict()
    c.max_speed = 1.2  # rad/s per joint (the original's controller speed), capped by the joint limits
    c.accel = 4.0  # rad/s^2 along the path
    c.corner_dv = 0.15  # rad/s, largest joint-velocity jump allowed at a waypoint
    c.hold_tol = 2e-3  # rad, the arm has converged when every joint is this close to the last waypoint
    c.hold_max = 0.5  # s, longest hold after the trajectory
    return c


@dataclass(frozen=True)
class Trajectory:
    """A time-parametrised joint path.

    Attributes:
      waypoints: (k, 7) joint waypoints (consecutive duplicates removed).
      times: (k,) time (s) at which each waypoint is passed; ``times[0] = 0``.
      speeds: (k,) path speed ds/dt (rad/s) at each waypoint (0 at both ends).
      peak: (k - 1,) highest path speed reached on each segment.
      accel: Path acceleration (rad/s^2).
    """

    waypoints: np.ndarray
    times: np.ndarray
    speeds: np.ndarray
    peak: np.ndarray
    accel: float

    @property
    def duration(self) -> float:
        """Total time (s)."""
        return float(self.times[-1])

    @property
    def length(self) -> float:
        """Sum over segments of |dq| (rad)."""
        return float(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1).sum())

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint position (7,) and velocity (7,) at time t (clamped to [0, duration])."""
        w = self.waypoints
        if len(w) == 1 or t <= 0.0:
            return w[0].copy(), np.zeros(N_JOINTS)
        if t >= self.times[-1]:
            return w[-1].copy(), np.zeros(N_JOINTS)
        i = int(np.searchsorted(self.times, t, side="right") - 1)
        i = min(max(i, 0), len(w) - 2)
        dq = w[i + 1] - w[i]
        L = float(np.linalg.norm(dq))
        s, v = _profile(L, self.speeds[i], self.speeds[i + 1], self.peak[i], self.accel, t - self.times[i])
        u = dq / L
        return w[i] + s * u, v * u


def _segment_time(L: float, v0: float, v1: float, vp: float, a: float) -> float:
    """Duration of an accelerate-cruise-decelerate profile over length L."""
    d_acc = (vp * vp - v0 * v0) / (2 * a)
    d_dec = (vp * vp - v1 * v1) / (2 * a)
    cruise = max(L - d_acc - d_dec, 0.0)
    return (vp - v0) / a + (vp - v1) / a + (cruise / vp if vp > 0 else 0.0)


def _profile(L: float, v0: float, v1: float, vp: float, a: float, tau: float) -> tuple[float, float]:
    """Distance and speed at local time tau on one segment's trapezoidal profile."""
    t_acc = (vp - v0) / a
    d_acc = (vp * vp - v0 * v0) / (2 * a)
    d_dec = (vp * vp - v1 * v1) / (2 * a)
    cruise = max(L - d_acc - d_dec, 0.0)
    t_cruise = cruise / vp if vp > 0 else 0.0
    if tau < t_acc:
        return v0 * tau + 0.5 * a * tau * tau, v0 + a * tau
    if tau < t_acc + t_cruise:
        return d_acc + vp * (tau - t_acc), vp
    r = min(tau - t_acc - t_cruise, (vp - v1) / a)
    return min(d_acc + cruise + vp * r - 0.5 * a * r * r, L), max(vp - a * r, v1)


def joint_speed_limits(config: ConfigDict | None = None, max_velocity: np.ndarray | None = None) -> np.ndarray:
    """Per-joint speed caps (7,): ``min(config.max_speed, joint velocity limit)``."""
    c = config or default_config()
    vmax = PANDA_MAX_VELOCITY if max_velocity is None else np.asarray(max_velocity, dtype=float)
    return np.minimum(float(c.max_speed), vmax)


def time_parametrize(
    path: np.ndarray, config: ConfigDict | None = None, max_velocity: np.ndarray | None = None
) -> Trajectory:
    """Time-parametrises a joint path (k, 7) within the joint speed limits (see the module docstring).

    Args:
      path: (k, 7) waypoints, k >= 1.
      config: :func:`default_config` if None.
      max_velocity: (7,) joint velocity limits (rad/s); the Panda's data-sheet values if None.
    """
    c = config or default_config()
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != N_JOINTS or len(path) < 1:
        raise ValueError(f"path must have shape (k, 7) with k >= 1, got {path.shape}")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    w = path[keep]
    a = float(c.accel)
    if len(w) == 1:
        return Trajectory(w, np.zeros(1), np.zeros(1), np.zeros(0), a)
    caps = joint_speed_limits(c, max_velocity)
    dq = np.diff(w, axis=0)
    L = np.linalg.norm(dq, axis=1)
    u = dq / L[:, None]
    v_seg = np.min(caps[None, :] / np.maximum(np.abs(u), 1e-12), axis=1)
    n = len(w)
    v = np.zeros(n)
    for k in range(1, n - 1):
        jump = float(np.linalg.norm(u[k] - u[k - 1]))
        v[k] = min(v_seg[k - 1], v_seg[k], c.corner_dv / jump if jump > 1e-12 else np.inf)
    for k in range(n - 1):  # forward: reachable by accelerating
        v[k + 1] = min(v[k + 1], np.sqrt(v[k] ** 2 + 2 * a * L[k]))
    for k in range(n - 2, -1, -1):  # backward: able to brake
        v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * a * L[k]))
    peak = np.minimum(v_seg, np.sqrt((2 * a * L + v[:-1] ** 2 + v[1:] ** 2) / 2))
    peak = np.maximum(peak, np.maximum(v[:-1], v[1:]))
    durations = np.array([_segment_time(L[k], v[k], v[k + 1], peak[k], a) for k in range(n - 1)])
    return Trajectory(w, np.concatenate([[0.0], np.cumsum(durations)]), v, peak, a)


class ExecutionResult(NamedTuple):
    """The outcome of executing one trajectory.

    Attributes:
      duration: Simulated seconds, trajectory plus the final hold.
      max_tracking_error: Largest |q - q_des| over joints and steps during the trajectory (rad).
      final_error: |q - q_end| (infinity norm, rad) when the hold ended.
      stopped: The ``until`` condition ended the trajectory early.
      steps: MuJoCo steps taken.
    """

    duration: float
    max_tracking_error: float
    final_error: float
    steps: int
    stopped: bool = False


def execute(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    trajectory: Trajectory,
    config: ConfigDict | None = None,
    on_step: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None,
    until: Callable[[mujoco.MjModel, mujoco.MjData], bool] | None = None,
) -> ExecutionResult:
    """Runs a trajectory on the Panda's position + velocity servos in MuJoCo C.

    Args:
      m, d: The world (robot joints, ``panda/pos*`` and ``panda/vel*`` actuators).
      trajectory: From :func:`time_parametrize`; its first waypoint should be the arm's current configuration.
      config: :func:`default_config` if None (hold tolerance and length).
      on_step: Called after every step (e.g. to record frames).
      until: Stop condition tested after every step (e.g. the suction cup touches the object); when it holds,
        the arm is held where it is commanded to be at that instant.
    """
    c = config or default_config()
    pos_ids, vel_ids = actuator_ids(m)
    qadr, dadr = joint_qpos_adr(m), joint_dof_adr(m)
    dt = m.opt.timestep
    t0 = d.time
    steps = 0
    worst = 0.0
    n_traj = int(np.ceil(trajectory.duration / dt))
    q_des = trajectory.waypoints[0]
    k = 0
    for k in range(1, n_traj + 1):
        q_des, qd_des = trajectory.sample(k * dt)
        d.ctrl[pos_ids] = q_des
        d.ctrl[vel_ids] = qd_des
        mujoco.mj_step(m, d)
        steps += 1
        worst = max(worst, float(np.max(np.abs(d.qpos[qadr] - q_des))))
        if on_step is not None:
            on_step(m, d)
        if until is not None and until(m, d):
            break
    q_end = q_des if until is not None and k < n_traj else trajectory.waypoints[-1]
    d.ctrl[pos_ids] = q_end
    d.ctrl[vel_ids] = 0.0
    err = float(np.max(np.abs(d.qpos[qadr] - q_end)))
    for _ in range(int(np.ceil(c.hold_max / dt))):
        if err <= c.hold_tol and float(np.max(np.abs(d.qvel[dadr]))) < 0.05:
            break
        mujoco.mj_step(m, d)
        steps += 1
        err = float(np.max(np.abs(d.qpos[qadr] - q_end)))
        if on_step is not None:
            on_step(m, d)
    return ExecutionResult(
        duration=float(d.time - t0),
        max_tracking_error=worst,
        final_error=err,
        steps=steps,
        stopped=until is not None and k < n_traj,
    )


def hold(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    q: np.ndarray,
    seconds: float,
    on_step: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None,
) -> None:
    """Holds the arm at q (7,) for ``seconds`` of simulated time (``on_step`` called after every step)."""
    pos_ids, vel_ids = actuator_ids(m)
    d.ctrl[pos_ids] = q
    d.ctrl[vel_ids] = 0.0
    for _ in range(int(np.ceil(seconds / m.opt.timestep))):
        mujoco.mj_step(m, d)
        if on_step is not None:
            on_step(m, d)


def model_speed_limits(m: mujoco.MjModel, config: ConfigDict | None = None) -> np.ndarray:
    """Per-joint speed caps (7,) from a model's ``panda/max_velocity`` numeric and the config."""
    return joint_speed_limits(config, model_max_velocity(m))


class ContactMonitor:
    """Counts the robot's contacts during execution, other than its gripper's with the manipulated object.

    Called after every step (``execute(..., on_step=monitor)``). A contact counts when its distance is negative
    (penetration) and one side is a robot geom (``panda/`` links or ``gripper/``): arm-pile, arm-shelf and
    arm-table contacts, and the arm's links touching the target. The suction contact (any ``gripper/`` geom
    with the target) does not count.

    Args:
      m: The world model.
      target_geoms: Collision geom ids of the manipulated object.

    Attributes:
      steps: Steps with at least one counted contact.
      pairs: Counted contact geom-name pairs (sorted) -> steps they were in contact.
    """

    def __init__(self, m: mujoco.MjModel, target_geoms: np.ndarray):
        names = [m.geom(i).name for i in range(m.ngeom)]
        self._names = names
        self._robot = np.array([is_robot_geom(n) for n in names])
        self._gripper = np.array([is_gripper_geom(n) for n in names])
        self._target = np.zeros(m.ngeom, dtype=bool)
        self._target[np.asarray(target_geoms, dtype=int)] = True
        self.steps = 0
        self.pairs: dict[tuple[str, str], int] = {}

    def __call__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        n = d.ncon
        if n == 0:
            return
        g = d.contact.geom[:n]
        a, b = g[:, 0], g[:, 1]
        hit = (d.contact.dist[:n] < 0) & (self._robot[a] | self._robot[b])
        hit &= ~gripper_target_contacts(g, self._gripper, self._target)
        if not hit.any():
            return
        self.steps += 1
        for key in {tuple(sorted((self._names[i], self._names[j]))) for i, j in g[hit]}:
            self.pairs[key] = self.pairs.get(key, 0) + 1  # type: ignore[index]

    def summary(self, top: int = 3) -> str:
        """The most frequent pairs, e.g. ``panda/link7_c0-obj3/003_cracker_box/hull0 (41 steps)``."""
        ranked = sorted(self.pairs.items(), key=lambda kv: -kv[1])[:top]
        return ", ".join(f"{a}-{b} ({k} steps)" for (a, b), k in ranked)
