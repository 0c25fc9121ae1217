"""Executing a task's plans on the simulated Panda, motion by motion, with the records the task result is made of.

:func:`rb.pipeline.run_task` decides what to plan and in which order; this module holds what it does with a plan
once made: the mutable state of one task's execution (:class:`TaskRun`: the simulation, the suction cup, the contact
monitor, the executed motions, the pictures, the video's recorder), the clock that charges wall time to planning, the
execution of a transport (reach, approach with a seek until the cup touches, suction, lift, the put replanned for the
grasp actually made, insertion, release, retreat) and the wait for a released object to come to rest.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from ml_collections import ConfigDict

from plan import execute as execute_lib
from plan import primitives, transport
from rb import video
from rbcore.errors import RenderError
from rbcore.geometry import pose_inv, pose_mul
from sim import render
from sim.robot import JOINT_LIMITS, joint_qpos_adr
from sim.settle import SettleParams, WindowSettle
from sim.suction import Suction
from sim.task import TaskScene


@dataclass(frozen=True)
class MotionRecord:
    """One executed arm motion.

    Attributes:
      name: ``reach``, ``approach``, ``seek``, ``lift``, ``transfer``, ``insert``, ``retreat`` (with a stage
        prefix).
      execution_time: Simulated seconds (trajectory and final hold).
      length: Sum |dq| (rad).
      max_tracking_error: Largest joint tracking error during the motion (rad).
    """

    name: str
    execution_time: float
    length: float
    max_tracking_error: float


@dataclass
class TaskRun:
    """Mutable state of one task's execution (host loop)."""

    ts: TaskScene
    d: mujoco.MjData
    suction: Suction
    config: ConfigDict
    out: Path | None
    planning_time: float = 0.0
    n_checks: int = 0
    motions: list[MotionRecord] = field(default_factory=list)
    pictures: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    extra_time: float = 0.0
    contacts: execute_lib.ContactMonitor | None = None
    released: dict[str, np.ndarray] = field(default_factory=dict)  # stage -> the target's pose when the cup let go
    recorder: video.Recorder | None = None  # samples the states of a video (rb.video)

    def __post_init__(self) -> None:
        if self.recorder is not None:  # the state the run starts from
            self.recorder(self.m, self.d)

    @property
    def m(self) -> mujoco.MjModel:
        return self.ts.world.model

    def q(self) -> np.ndarray:
        return self.d.qpos[joint_qpos_adr(self.m)].copy()

    def q_plan(self) -> np.ndarray:
        """The arm's configuration as a planning start: clipped into the joint limits, which the position servos
        can overshoot by a little after a motion that ends at a limit (execution starts from the true q)."""
        return np.clip(self.q(), JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])

    def target_pose(self) -> np.ndarray:
        return self.ts.world.object_poses(self.d)[self.ts.target]

    def on_step(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        """After every simulation step: the contact monitor and the video's recorder."""
        if self.contacts is not None:
            self.contacts(m, d)
        if self.recorder is not None:
            self.recorder(m, d)

    def mark_stage(self, stage: str) -> None:
        """The stage (:data:`rb.video.STAGES`) of what is executed from now on, for the video's captions."""
        if self.recorder is not None:
            self.recorder.stage = stage

    def move(self, name: str, path: np.ndarray, until=None) -> bool:
        """Executes a path from the arm's current configuration; returns whether ``until`` stopped it."""
        self.mark_stage(video.motion_stage(name, reoriented="reorient" in self.released))
        path = np.vstack([self.q()[None], np.asarray(path)[1:]])
        traj = execute_lib.time_parametrize(path, self.config.execute, execute_lib.PANDA_MAX_VELOCITY)
        r = execute_lib.execute(self.m, self.d, traj, self.config.execute, on_step=self.on_step, until=until)
        self.motions.append(MotionRecord(name, r.duration, traj.length, r.max_tracking_error))
        return r.stopped

    def hold(self, seconds: float) -> None:
        """Holds the arm where it is, contacts counted."""
        execute_lib.hold(self.m, self.d, self.q(), seconds, on_step=self.on_step)

    def picture(self, name: str, views: tuple[str, ...] = ("overview",)) -> None:
        if self.out is None or self.notes:
            return
        try:
            for view in views:
                img = render.render_scene(self.m, self.d, view)
                self.pictures.append(
                    render.save_png(img, self.out / f"state_{len(self.pictures):02d}_{name}_{view}.png")
                )
        except RenderError as e:
            self.notes.append(str(e))


class PlanningClock:
    """Adds the wall time of ``with`` blocks to a run's planning time."""

    def __init__(self, run: TaskRun):
        self.run = run

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc) -> None:
        self.run.planning_time += time.perf_counter() - self.t0


def _tcp_pose(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    site = m.site("gripper/tcp").id
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, d.site_xmat[site])
    return np.concatenate([d.site_xpos[site], quat])


def execute_transport(
    run: TaskRun,
    ctx: primitives.MotionContext,
    plan: transport.TransportPlan,
    T_world_obj_to: np.ndarray,
    offset: np.ndarray,
    stage: str,
) -> str:
    """Executes a transport plan; returns a failure message or ""."""
    run.move(f"{stage}/reach", plan.to_pregrasp)
    target = run.ts.target

    def touching(m: mujoco.MjModel, d: mujoco.MjData) -> bool:
        return run.suction.touching(d) == target

    run.move(f"{stage}/approach", plan.pick.approach, until=touching)
    mujoco.mj_forward(run.m, run.d)
    if not touching(run.m, run.d):
        # The hulls the simulation collides with need not coincide with the sampled visual surface, and a cup that
        # touched may have lost the contact while the arm came to rest (the object pushed away, the cup bounced
        # off): drive on along the suction axis until the cup touches (the original drives 8-12 cm until contact).
        with PlanningClock(run):
            q = run.q_plan()
            seek = primitives.straight_line(
                ctx, q, primitives.translate_local(ctx.ik.fk(q), np.array([0.0, 0.0, ctx.config.seek]))
            )
        if seek is not None:
            run.move(f"{stage}/seek", seek, until=touching)
    held = run.suction.grasp(run.m, run.d)
    if held != run.ts.target:
        return f"{stage}: the suction cup did not touch the target (touching: {held})"
    run.move(f"{stage}/lift", plan.pick.lift)
    run.picture(f"{stage}_picked")
    mujoco.mj_forward(run.m, run.d)
    with PlanningClock(run):
        T_tcp_obj = pose_mul(pose_inv(_tcp_pose(run.m, run.d)), run.target_pose())
        adapted = transport.replan_put(ctx, plan, T_tcp_obj, T_world_obj_to, offset)
    transfer, put = adapted if adapted is not None else (plan.transfer, plan.put)
    run.move(f"{stage}/transfer", transfer)
    run.move(f"{stage}/insert", put.insert)
    run.released[stage] = run.target_pose()
    with run.suction.letting_go(run.d):  # the cup's contacts are off until the gripper has retreated
        run.move(f"{stage}/retreat", put.insert[::-1])
    return ""


def settle_target(run: TaskRun) -> float:
    """Steps (arm holding) until the target rests; returns the simulated seconds."""
    params = SettleParams(horizon=run.config.settle_max)
    tracker = WindowSettle(1, params)
    m, d = run.m, run.d
    q = run.q()
    t0 = d.time
    run.mark_stage("settle")
    steps = max(1, round(params.window / m.opt.timestep))
    while d.time - t0 < params.horizon:
        execute_lib.hold(m, d, q, steps * m.opt.timestep, on_step=run.on_step)
        if tracker.update(run.target_pose()[None])[0]:
            break
    return float(d.time - t0)
