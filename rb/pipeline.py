"""The traditional pick-(reorient-)place pipeline, end to end on one task, with the heuristic reorientation baseline.

1. Perception stand-ins: the target's pose (ground truth, as from pose estimation), the pile heightmap without
   the target, grasps on the target's visible surface (virtual camera above the pile) and on its goal pose
   (virtual camera out of the shelf opening).
2. **Direct**: pick the target with a goal grasp and place it (:func:`plan.primitives.plan_transport`).
3. Otherwise **reorient** with the heuristic baseline (:mod:`plan.reorient`): for a goal grasp, the upright
   pose yawed so that grasp faces the robot, at a free spot of the reorientation area, accepted when the goal
   grasp is feasible at the predicted settled pose; pick the target with one of its visible grasps (upward
   normals first; the yaw about the suction axis chosen at the pick, since the put onto the open table is the
   easy side), put it there, release, let it settle; then regrasp it with a goal grasp and place it.
4. Every motion is time-parametrised and executed on the simulated Panda (:mod:`plan.execute`) with suction
   (:class:`sim.suction.Suction`); the placed pose is scored by ADD-S AUC (:mod:`plan.metric`).

Planning time is wall clock of all planning work (grasp sampling, IK, collision checks, RRT); execution time is
simulated time of the arm's motions and of letting the object settle.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from ml_collections import ConfigDict

from plan import execute as execute_lib
from plan import grasps as grasps_lib
from plan import metric, primitives, reorient
from plan.collision import CollisionChecker, PlanningScene, pile_heightmap
from plan.ik import IKSolver
from plan.planner import MotionPlanner
from rb.errors import RenderError
from rb.geometry import pose_inv, pose_mul, rotate
from sim import objects as object_registry
from sim import render, shelf
from sim.robot import HOME_Q, JOINT_LIMITS, joint_qpos_adr
from sim.settle import SettleParams, WindowSettle
from sim.suction import Suction
from sim.task import TaskScene


def default_config() -> ConfigDict:
    """Pipeline settings (each part's config is nested)."""
    c = ConfigDict()
    c.grasps = grasps_lib.default_config()
    c.grasps.width = 160
    c.grasps.height = 120
    c.grasps.edge_px = 2
    c.grasps.normal_px = 1
    c.primitives = primitives.default_config()
    c.execute = execute_lib.default_config()
    c.reorient = reorient.default_config()
    c.reorient_goal_grasps = 6  # goal grasps tried for a heuristic reorientation pose
    c.reorient_positions = 2  # free positions tried per goal grasp
    c.regrasp_ik_restarts = 8  # IK restarts of the regrasp after a reorientation (the search before uses fewer)
    c.pick_min_normal_z = -0.1  # pick grasps whose world normal points further down are not tried
    c.settle_max = 3.0  # s, letting the reoriented object come to rest
    c.final_hold = 0.5  # s after the final release
    return c


@dataclass(frozen=True)
class MotionRecord:
    """One executed arm motion.

    Attributes:
      name: ``reach``, ``approach``, ``lift``, ``transfer``, ``insert``, ``retreat`` (with a stage prefix).
      execution_time: Simulated seconds (trajectory and final hold).
      length: Sum |dq| (rad).
      max_tracking_error: Largest joint tracking error during the motion (rad).
    """

    name: str
    execution_time: float
    length: float
    max_tracking_error: float


@dataclass(frozen=True)
class TaskResult:
    """The outcome of one task.

    Attributes:
      task: Task string (``SEED:FACE:INDEX``).
      gripper: Gripper name.
      target_class: Class of the target object.
      direct: Direct pick-and-place was planned (no reorientation needed).
      reoriented: A reorientation was executed.
      reorient_success: After the reorientation a goal grasp could be planned (None when not reoriented).
      placed: A place motion was executed.
      adds: ADD-S (m) of the final pose against the goal (inf when nothing was placed).
      adds_auc: ADD-S AUC over 0..10 cm.
      success: ``adds_auc > 0.9``.
      planning_time: Wall-clock seconds of planning.
      execution_time: Simulated seconds of execution (arm motions and settling).
      trajectory_length: Sum |dq| (rad) of the executed motions.
      n_checks: Collision checks.
      arm_motion_times: Wall-clock seconds of each RRT-Connect query.
      motions: The executed motions.
      failure: Why the task failed ("" on success).
      pictures: Files written.
    """

    task: str
    gripper: str
    target_class: str
    direct: bool
    reoriented: bool
    reorient_success: bool | None
    placed: bool
    adds: float
    adds_auc: float
    success: bool
    planning_time: float
    execution_time: float
    trajectory_length: float
    n_checks: int
    arm_motion_times: tuple[float, ...]
    motions: tuple[MotionRecord, ...]
    failure: str
    pictures: tuple[Path, ...] = ()


@dataclass
class _Run:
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

    def move(self, name: str, path: np.ndarray, until=None) -> bool:
        """Executes a path from the arm's current configuration; returns whether ``until`` stopped it."""
        path = np.vstack([self.q()[None], np.asarray(path)[1:]])
        traj = execute_lib.time_parametrize(path, self.config.execute, execute_lib.PANDA_MAX_VELOCITY)
        r = execute_lib.execute(self.m, self.d, traj, self.config.execute, until=until)
        self.motions.append(MotionRecord(name, r.duration, traj.length, r.max_tracking_error))
        return r.stopped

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


class _Clock:
    """Adds the wall time of ``with`` blocks to a run's planning time."""

    def __init__(self, run: _Run):
        self.run = run

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc) -> None:
        self.run.planning_time += time.perf_counter() - self.t0


def _context(
    run: _Run,
    rng: np.random.Generator,
    T_world_target: np.ndarray,
    put_cache: dict[bytes, primitives.PutPlan | None] | None = None,
    ik_restarts: int | None = None,
) -> primitives.MotionContext:
    """A fresh planning scene from the current simulation state (heightmap without the target, shelf row).

    ``put_cache`` carries put plans over from an earlier context (the shelf does not change); ``ik_restarts``
    overrides the primitives' IK effort.
    """
    ts = run.ts
    hm = pile_heightmap(ts.world, run.d, exclude=(ts.target,))
    ps = PlanningScene(
        gripper=ts.gripper,
        heightmap=hm,
        target_class=ts.target_class,
        T_world_target=T_world_target,
        static_objects=tuple((ts.goal.class_name, p) for p in ts.goal.row_poses),
        shelf_config=ts.shelf_config,
    )
    checker = CollisionChecker(ps)
    return primitives.MotionContext(
        checker=checker,
        ik=IKSolver(ts.gripper),
        planner=MotionPlanner(checker),
        rng=rng,
        config=run.config.primitives if ik_restarts is None else _with_restarts(run.config.primitives, ik_restarts),
        target_class=ts.target_class,
        put_cache={} if put_cache is None else put_cache,
    )


def _with_restarts(primitives_config: ConfigDict, ik_restarts: int) -> ConfigDict:
    c = primitives_config.copy_and_resolve_references()
    c.ik_restarts = int(ik_restarts)
    return c


def goal_grasps(ts: TaskScene, d: mujoco.MjData, rng: np.random.Generator, config: ConfigDict) -> grasps_lib.GraspSet:
    """Grasps visible from the shelf opening on the target placed at its goal pose (a scratch copy of ``d``)."""
    m = ts.world.model
    scratch = mujoco.MjData(m)
    scratch.qpos[:] = d.qpos
    poses = ts.world.object_poses(scratch)
    poses[ts.target] = ts.goal.goal_pose
    ts.world.set_object_poses(scratch, poses)
    mujoco.mj_kinematics(m, scratch)
    cam = grasps_lib.goal_camera(ts.goal.goal_pose, shelf.OPENING_DIRECTION, config)
    g, _ = grasps_lib.sample_grasps(m, scratch, ts.world.object_bodies, ts.target, cam, rng, config)
    return g


def pick_grasps(ts: TaskScene, d: mujoco.MjData, rng: np.random.Generator, config: ConfigDict) -> grasps_lib.GraspSet:
    """Grasps on the visible surface of the target where it lies now."""
    mujoco.mj_kinematics(ts.world.model, d)
    T = ts.world.object_poses(d)[ts.target]
    cam = grasps_lib.pick_camera(T, config)
    g, _ = grasps_lib.sample_grasps(ts.world.model, d, ts.world.object_bodies, ts.target, cam, rng, config)
    return g


def pick_grasp_order(T_world_obj: np.ndarray, grasps: grasps_lib.GraspSet, min_normal_z: float) -> list[int]:
    """Grasp indices by descending world-z of the surface normal, those below ``min_normal_z`` left out.

    Approaching from above keeps the wrist out of the clutter around the object, so those grasps are tried first.
    """
    nz = rotate(np.broadcast_to(T_world_obj[3:], (len(grasps), 4)), grasps.normals)[:, 2]
    return [int(i) for i in np.argsort(-nz, kind="stable") if nz[i] >= min_normal_z]


def _tcp_pose(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    site = m.site("gripper/tcp").id
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, d.site_xmat[site])
    return np.concatenate([d.site_xpos[site], quat])


def _execute_transport(
    run: _Run,
    ctx: primitives.MotionContext,
    plan: primitives.TransportPlan,
    T_world_obj_to: np.ndarray,
    offset: np.ndarray,
    stage: str,
) -> str:
    """Executes a transport plan; returns a failure message or ""."""
    run.move(f"{stage}/reach", plan.to_pregrasp)
    target = run.ts.target

    def touching(m: mujoco.MjModel, d: mujoco.MjData) -> bool:
        return run.suction.touching(d) == target

    if not run.move(f"{stage}/approach", plan.pick.approach, until=touching):
        # The hulls the simulation collides with need not coincide with the sampled visual surface: push on.
        with _Clock(run):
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
    with _Clock(run):
        T_tcp_obj = pose_mul(pose_inv(_tcp_pose(run.m, run.d)), run.target_pose())
        adapted = primitives.replan_put(ctx, plan, T_tcp_obj, T_world_obj_to, offset)
    transfer, put = adapted if adapted is not None else (plan.transfer, plan.put)
    run.move(f"{stage}/transfer", transfer)
    run.move(f"{stage}/insert", put.insert)
    run.suction.release(run.d)
    run.move(f"{stage}/retreat", put.insert[::-1])
    return ""


def _settle(run: _Run) -> float:
    """Steps (arm holding) until the target rests; returns the simulated seconds."""
    params = SettleParams(horizon=run.config.settle_max)
    tracker = WindowSettle(1, params)
    m, d = run.m, run.d
    q = run.q()
    t0 = d.time
    steps = max(1, round(params.window / m.opt.timestep))
    while d.time - t0 < params.horizon:
        execute_lib.hold(m, d, q, steps * m.opt.timestep)
        if tracker.update(run.target_pose()[None])[0]:
            break
    return float(d.time - t0)


def _plan_reorientation(
    ctx: primitives.MotionContext,
    ts: TaskScene,
    heightmap: np.ndarray,
    T0: np.ndarray,
    goal: grasps_lib.GraspSet,
    picks: grasps_lib.GraspSet,
    place_offset: np.ndarray,
    config: ConfigDict,
) -> tuple[primitives.TransportPlan, int, np.ndarray] | None:
    """The heuristic reorientation: (transport to the reorientation pose, goal grasp index, that pose) or None."""
    obj = object_registry.load(ts.target_class)
    pts = obj.points()
    positions = reorient.free_positions(heightmap, obj.longest_extent, config.reorient)[: config.reorient_positions]
    above = np.array([0.0, 0.0, config.primitives.reorient_above])
    pick_order = pick_grasp_order(T0, picks, config.pick_min_normal_z)
    # Only goal grasps that can be placed at all are worth a reorientation (the put side is cached); lazily.
    placeable = (
        gi
        for gi in range(len(goal))
        if primitives.plan_put(ctx, ts.goal.goal_pose, goal.T_obj_tcp[gi], place_offset, HOME_Q) is not None
    )
    for gi in itertools.islice(placeable, config.reorient_goal_grasps):
        quat = reorient.heuristic_orientation(obj.upright_quat, goal.normals[gi])
        for xy in positions:
            R = reorient.pose_on_table(quat, xy, pts, config.reorient.clearance)
            R_rest = reorient.pose_on_table(quat, xy, pts, 0.0)
            feasible = primitives.screen_transport(
                ctx, R_rest, ts.goal.goal_pose, goal.T_obj_tcp[gi], place_offset, HOME_Q
            )
            if next(feasible, None) is None:
                continue
            plan = primitives.plan_transport(ctx, T0, R, picks, above, HOME_Q, order=pick_order, pick_first=True)
            if plan is not None:
                return plan, gi, R
    return None


def run_task(
    ts: TaskScene,
    seed: int = 0,
    config: ConfigDict | None = None,
    out: Path | None = None,
) -> TaskResult:
    """Runs the pipeline on one task scene.

    Args:
      ts: The task (:func:`sim.task.build_task_scene`).
      seed: Seeds grasp sampling, IK restarts and the planner (``np.random.default_rng(seed)``).
      config: :func:`default_config` if None.
      out: Folder for pictures of the key states (None: no pictures).
    """
    c = config or default_config()
    rng = np.random.default_rng(seed)
    d = ts.new_data()
    run = _Run(ts, d, Suction(ts.world), c, Path(out) if out is not None else None)
    run.picture("initial", ("overview", "pile"))
    place_offset = shelf.OPENING_DIRECTION * c.primitives.preplace_distance
    goal_pose = ts.goal.goal_pose
    failure = ""
    reoriented = False
    reorient_success: bool | None = None
    placed = False
    rrt_times: list[float] = []
    with _Clock(run):
        T0 = run.target_pose()
        ctx = _context(run, rng, T0)
        goal = goal_grasps(ts, d, rng, c.grasps)
        plan = primitives.plan_transport(ctx, T0, goal_pose, goal, place_offset, HOME_Q) if len(goal) else None
    direct = plan is not None
    if plan is not None:
        failure = _execute_transport(run, ctx, plan, goal_pose, place_offset, "place")
        placed = not failure
    elif not len(goal):
        failure = "no grasp is visible on the goal pose"
    else:
        with _Clock(run):
            picks = pick_grasps(ts, d, rng, c.grasps)
            heightmap = ctx.checker.scene.heightmap  # the scene has not changed since the context was made
            assert heightmap is not None  # _context always passes the pile heightmap
            found = _plan_reorientation(ctx, ts, heightmap, T0, goal, picks, place_offset, c) if len(picks) else None
        if found is None:
            failure = "no heuristic reorientation could be planned"
        else:
            reo_plan, gi, R = found
            above = np.array([0.0, 0.0, c.primitives.reorient_above])
            failure = _execute_transport(run, ctx, reo_plan, R, above, "reorient")
            reoriented = not failure
            if reoriented:
                run.extra_time += _settle(run)
                run.picture("reoriented")
                rrt_times += ctx.rrt_times
                run.n_checks += ctx.checker.n_checks
                with _Clock(run):
                    T1 = run.target_pose()
                    # Committed now (the object was moved): search the regrasp harder, and keep only the put
                    # plans that were found (a put that failed with less IK effort may succeed now).
                    found_puts: dict[bytes, primitives.PutPlan | None] = {
                        k: v for k, v in ctx.put_cache.items() if v is not None
                    }
                    ctx = _context(run, rng, T1, found_puts, c.regrasp_ik_restarts)
                    order = [gi] + [i for i in range(len(goal)) if i != gi]
                    plan = primitives.plan_transport(ctx, T1, goal_pose, goal, place_offset, run.q_plan(), order)
                reorient_success = plan is not None
                if plan is None:
                    failure = "regrasp: no goal grasp could be planned on the reoriented object"
                else:
                    failure = _execute_transport(run, ctx, plan, goal_pose, place_offset, "place")
                    placed = not failure
    rrt_times += ctx.rrt_times
    run.n_checks += ctx.checker.n_checks
    if placed:
        execute_lib.hold(run.m, run.d, run.q(), c.final_hold)
        run.extra_time += c.final_hold
    pts = object_registry.load(ts.target_class).points()
    score = metric.evaluate_placement(pts, run.target_pose(), goal_pose)
    if placed and not score.success and not failure:
        failure = f"placed off the goal (ADD-S {100 * score.adds:.1f} cm)"
    run.picture("final", ("overview", "shelf"))
    return TaskResult(
        task=str(ts.task),
        gripper=ts.gripper,
        target_class=ts.target_class,
        direct=direct,
        reoriented=reoriented,
        reorient_success=reorient_success,
        placed=placed,
        adds=score.adds if placed else float("inf"),
        adds_auc=score.auc if placed else 0.0,
        success=placed and score.success,
        planning_time=run.planning_time,
        execution_time=sum(mo.execution_time for mo in run.motions) + run.extra_time,
        trajectory_length=sum(mo.length for mo in run.motions),
        n_checks=run.n_checks,
        arm_motion_times=tuple(rrt_times),
        motions=tuple(run.motions),
        failure=failure,
        pictures=tuple(run.pictures),
    )


def result_to_json(result: TaskResult) -> dict:
    """A JSON-serialisable dict of a task result (for files; code passes :class:`TaskResult` around)."""
    raw = dataclasses.asdict(result)
    raw["pictures"] = [str(p) for p in result.pictures]
    raw["adds"] = None if not np.isfinite(result.adds) else result.adds
    return raw


def format_results(results: list[TaskResult]) -> str:
    """A plain-text table of task results with a summary line."""
    head = (
        f"{'task':<16} {'gripper':<8} {'target':<20} {'direct':>6} {'reor.':>5} {'placed':>6} {'AUC':>5} "
        f"{'ok':>3} {'plan s':>6} {'exec s':>6} {'traj rad':>8}  failure"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        reo = "-" if r.reorient_success is None else ("yes" if r.reorient_success else "no")
        lines.append(
            f"{r.task:<16} {r.gripper:<8} {r.target_class:<20} {r.direct!s:>6} {reo:>5} {r.placed!s:>6} "
            f"{r.adds_auc:>5.3f} {'yes' if r.success else 'no':>3} {r.planning_time:>6.2f} {r.execution_time:>6.2f} "
            f"{r.trajectory_length:>8.2f}  {r.failure}"
        )
    n = len(results)
    if n:
        ok = sum(r.success for r in results)
        lines.append(f"success {ok}/{n}; direct {sum(r.direct for r in results)}/{n}")
    return "\n".join(lines)
