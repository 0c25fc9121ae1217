"""The pick-(reorient-)place pipeline, end to end on one task, with a chosen reorientation method.

1. Perception stand-ins: the target's pose (ground truth, as from pose estimation), the pile heightmap without
   the target, grasps on the target's visible surface (virtual camera above the pile) and on its goal pose
   (virtual camera out of the shelf opening). The planning scene holds the other pile objects' collision hulls at
   their simulator poses (``scene = "geometry"``, as the original checked the real geometry) or the pile's 2.5-D
   height field (``scene = "heightmap"``, the perception option).
2. **Direct**: from the start configuration (above the pile, where the original's camera looks from), pick the
   target with a goal grasp and place it (:func:`plan.transport.plan_transport`). When it does not plan, the
   stage where each goal grasp fails is diagnosed (:func:`plan.transport.diagnose_transport`).
3. Otherwise **reorient** with a method of :mod:`rb.reorient_methods`: pick the target in the pile, put it down
   at the method's pose, release, let it settle; then regrasp it with a goal grasp and place it.
4. Every motion is time-parametrised and executed on the simulated Panda (:mod:`rb.task_execution`, on
   :mod:`plan.execute`) with suction (:class:`sim.suction.Suction`); the robot's contacts other than the suction
   cup's with the target are counted at every step (:class:`plan.execute.ContactMonitor`) and fail the task; the
   placed pose is scored by ADD-S AUC (:mod:`plan.metric`).

Planning time is wall clock of all planning work (grasp sampling, IK, collision checks, RRT); execution time is
simulated time of the arm's motions and of letting the object settle. The reorientation's own figures (the
paper's columns) are kept apart: the wall time of the method's search, and the simulated time and joint-space
length of the reorientation carry (post-grasp -> pre-place -> place: the lift, transfer and insertion).
"""

from __future__ import annotations

import dataclasses
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from ml_collections import ConfigDict

from plan import execute as execute_lib
from plan import grasps as grasps_lib
from plan import metric, primitives, transport
from plan.ik import IKSolver
from plan.planning_scene import PlanningScene, pile_heightmap
from rb import reorient_methods, task_execution, video
from rbcore.errors import ConfigError, unknown
from rbcore.world import PILE_CENTER_XY
from sim import drops, raycast, shelf
from sim import objects as object_registry
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL
from sim.grippers import GripperSpec
from sim.robot import HOME_Q
from sim.suction import Suction
from sim.task import TaskScene

SCENES = ("geometry", "heightmap")
STARTS = ("camera", "home")
# The reorientation carry (the paper's columns): execution time from the grasp through the lift to the post-grasp,
# then post-grasp -> pre-place -> place; the trajectory length from the post-grasp on (as the original sums it).
CARRY_MOTIONS = ("reorient/lift", "reorient/transfer", "reorient/insert")
CARRY_LENGTH_MOTIONS = ("reorient/transfer", "reorient/insert")


def grasp_config() -> ConfigDict:
    """The grasp sampling of the pipeline and of the labels (:func:`rb.datagen.default_pickable_config`): a
    160 x 120 virtual camera, whose pixels are twice as large as the default's, with the stencils halved to match."""
    c = grasps_lib.default_config()
    c.width = 160
    c.height = 120
    c.edge_px = 2
    c.normal_px = 1
    return c


def default_config() -> ConfigDict:
    """Pipeline settings (each part's config is nested)."""
    c = ConfigDict()
    c.scene = "geometry"  # see SCENES and the module docstring
    # The Panda's link geometry in planning and execution (sim.collision_models: "capsules" or "meshes"); the task
    # scene is built with it (sim.task.build_task_scene(..., collision=...)) and run_task refuses one that is not.
    c.robot_collision = DEFAULT_COLLISION_MODEL
    c.start = "camera"  # "camera": TCP at camera_tcp pointing down (the original's start); "home": HOME_Q
    c.camera_tcp = (*PILE_CENTER_XY, 0.6)  # m, above the pile centre
    c.grasps = grasp_config()
    c.primitives = primitives.default_config()
    c.execute = execute_lib.default_config()
    c.methods = reorient_methods.default_config()
    c.regrasp_ik_restarts = 8  # IK restarts of the regrasp after a reorientation (the search before uses fewer)
    c.regrasp_retry_restarts = 32  # where that regrasp does not plan, it is searched again with these
    c.settle_max = 3.0  # s, letting the reoriented object come to rest
    c.final_hold = 2.0  # s after the final release before scoring (the original: 480 steps at 1/240 s)
    c.diagnose = True  # when direct pick-and-place does not plan, diagnose each goal grasp's failing stage
    return c


def validate_config(c: ConfigDict) -> None:
    """Raises ConfigError for an unknown scene, start, robot collision model, pick-check mode or learned ranking,
    or a screen pool out of order."""
    if c.scene not in SCENES:
        raise ConfigError(unknown("planning scene", c.scene, SCENES))
    if c.robot_collision not in COLLISION_MODELS:
        raise ConfigError(unknown("robot collision model", c.robot_collision, COLLISION_MODELS))
    if c.start not in STARTS:
        raise ConfigError(unknown("start configuration", c.start, STARTS))
    if c.primitives.pick_checks not in primitives.PICK_CHECKS:
        raise ConfigError(unknown("pick check mode", c.primitives.pick_checks, primitives.PICK_CHECKS))
    r = c.methods.reorientbot
    from rb.selection import RANKS

    if r.rank not in RANKS:
        raise ConfigError(unknown("methods.reorientbot.rank", r.rank, RANKS))
    for name in c.methods:  # any method's block may bound its reorientations
        if (n := reorient_methods.max_reorientations(name, c.methods)) < 1:
            raise ConfigError(f"methods.{name}.max_reorientations must be >= 1, got {n}")
    if not 1 <= r.screen_pool <= r.screen_pool_max:
        raise ConfigError(
            "methods.reorientbot: need 1 <= screen_pool <= screen_pool_max, "
            f"got {r.screen_pool} and {r.screen_pool_max}"
        )


def start_configuration(gripper: GripperSpec, config: ConfigDict | None = None) -> np.ndarray:
    """The arm's start (7,): HOME_Q, or the TCP at ``camera_tcp`` with HOME_Q's orientation (deterministic IK)."""
    c = config or default_config()
    validate_config(c)
    if c.start == "home":
        return HOME_Q.copy()
    ik = IKSolver(gripper)
    T = ik.fk(HOME_Q)
    T[:3] = np.asarray(c.camera_tcp, dtype=float)
    r = ik.solve(T, q_init=HOME_Q, max_restarts=0)
    if not r.converged:
        raise ConfigError(f"camera_tcp {tuple(c.camera_tcp)} is out of the {gripper.name} arm's reach")
    return r.q


@dataclass(frozen=True)
class TaskResult:
    """The outcome of one task.

    Attributes:
      task: Task string (``SEED:FACE:INDEX``).
      gripper: Gripper name.
      method: Reorientation method (None: direct pick-and-place only).
      target_class: Class of the target object.
      direct: Direct pick-and-place was planned (no reorientation needed; False when not tried).
      direct_stage: Where direct pick-and-place failed (:data:`plan.transport.TRANSPORT_STAGES`, or
        ``no_goal_grasp``); "" when it planned, was not tried or not diagnosed.
      reoriented: A reorientation was executed.
      reorientations: Reorientations executed (more than one only with a method's ``max_reorientations``).
      reorient_success: After the reorientation a goal grasp could be planned (None when not reoriented).
      placed: A place motion was executed.
      adds: ADD-S (m) of the final pose against the goal (inf when nothing was placed).
      adds_auc: ADD-S AUC over 0..10 cm.
      success: ``adds_auc > 0.9`` and no robot contact during execution.
      adds_success: ``adds_auc > 0.9`` alone (the paper's criterion, contacts not counted).
      planning_time: Wall-clock seconds of planning (the whole task).
      execution_time: Simulated seconds of execution (arm motions and settling).
      trajectory_length: Sum |dq| (rad) of the executed motions.
      reorient_planning_time: Wall-clock seconds of the reorientation method's search (None when not run).
      reorient_execution_time: Simulated seconds of the reorientation carry (None when not reoriented).
      reorient_trajectory_length: Sum |dq| (rad) of the reorientation carry from the post-grasp on (None when not
        reoriented).
      reorient_screened: Whether the poses the method planned had passed its regrasp screen (False: planned
        unscreened after no pose passed; None: a method without the screen, or one that planned no pose).
      rest: The reorientation's actual rest pose against the drop that labels its release
        (:func:`sim.drops.rest_agreement`; None when not reoriented).
      robot_contacts: Simulation steps with a robot contact other than the suction cup's with the target.
      contact_pairs: The most frequent such contacts, as text.
      n_checks: Collision checks.
      arm_motion_times: Wall-clock seconds of each RRT-Connect query.
      motions: The executed motions.
      failure_stage: Where the task failed ("" on success); see :data:`FAILURE_STAGES`.
      failure: Why the task failed ("" on success).
      pictures: Files written.
    """

    task: str
    gripper: str
    method: str | None
    target_class: str
    direct: bool
    direct_stage: str
    reoriented: bool
    reorientations: int
    reorient_success: bool | None
    placed: bool
    adds: float
    adds_auc: float
    success: bool
    adds_success: bool
    planning_time: float
    execution_time: float
    trajectory_length: float
    reorient_planning_time: float | None
    reorient_execution_time: float | None
    reorient_trajectory_length: float | None
    reorient_screened: bool | None
    rest: drops.RestAgreement | None
    robot_contacts: int
    contact_pairs: str
    n_checks: int
    arm_motion_times: tuple[float, ...]
    motions: tuple[task_execution.MotionRecord, ...]
    failure_stage: str
    failure: str
    pictures: tuple[Path, ...] = ()


FAILURE_STAGES = (
    "no_goal_grasp",
    "direct",  # direct pick-and-place only, and it did not plan
    "reorient_pick",  # no grasp on the target in the pile can be picked (methods that check it)
    "reorient_plan",
    "reorient_suction",
    "regrasp_plan",
    "place_suction",
    "placed_off_goal",
    "execution_contact",
)


def _context(
    run: task_execution.TaskRun,
    rng: np.random.Generator,
    T_world_target: np.ndarray,
    put_cache: dict[bytes, primitives.PutPlan | None] | None = None,
    ik_restarts: int | None = None,
) -> tuple[primitives.MotionContext, np.ndarray]:
    """A fresh planning scene from the current simulation state, and the pile heightmap without the target.

    The scene holds the shelf, its row and either the other pile objects' hulls at their simulator poses or the
    pile's height field (``config.scene``). ``put_cache`` carries put plans over from an earlier context (the
    shelf does not change); ``ik_restarts`` overrides the primitives' IK effort.
    """
    ts = run.ts
    hm = pile_heightmap(ts.world, run.d, exclude=(ts.target,))
    geometry = run.config.scene == "geometry"
    poses = ts.world.object_poses(run.d)
    others = [i for i in range(len(ts.pile.classes)) if i != ts.target]
    ps = PlanningScene(
        gripper=ts.gripper,
        heightmap=None if geometry else hm,
        target_class=ts.target_class,
        T_world_target=T_world_target,
        static_objects=tuple((ts.goal.class_name, p) for p in ts.goal.row_poses),
        pile_objects=tuple((ts.world.object_classes[i], poses[i]) for i in others) if geometry else (),
        shelf_config=ts.shelf_config,
        collision=ts.collision,
    )
    prim = run.config.primitives
    config = prim if ik_restarts is None else primitives.with_restarts(prim, ik_restarts)
    return primitives.MotionContext.for_scene(ps, rng, config, put_cache=put_cache), hm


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


def pick_grasps(
    ts: TaskScene, d: mujoco.MjData, rng: np.random.Generator, config: ConfigDict, n: int | None = None
) -> grasps_lib.GraspSet:
    """Grasps on the visible surface of the target where it lies now (``n``: how many; default the config's)."""
    mujoco.mj_kinematics(ts.world.model, d)
    T = ts.world.object_poses(d)[ts.target]
    if n is not None:
        config = config.copy_and_resolve_references()
        config.n_grasps = int(n)
    cam = grasps_lib.pick_camera(T, config)
    g, _ = grasps_lib.sample_grasps(ts.world.model, d, ts.world.object_bodies, ts.target, cam, rng, config)
    return g


def run_task(
    ts: TaskScene,
    method: str | None = "heuristic",
    seed: int = 0,
    config: ConfigDict | None = None,
    out: Path | None = None,
    try_direct: bool = True,
    recorder: video.Recorder | None = None,
) -> TaskResult:
    """Runs the pipeline on one task scene.

    Args:
      ts: The task (:func:`sim.task.build_task_scene`).
      method: Reorientation method (:data:`rb.reorient_methods.METHODS`) used when direct pick-and-place does
        not plan; None stops there (the evaluation's direct filter).
      seed: Seeds grasp sampling, IK restarts and the planner (``np.random.default_rng(seed)``).
      config: :func:`default_config` if None.
      out: Folder for pictures of the key states (None: no pictures).
      try_direct: Plan direct pick-and-place first; False goes straight to the reorientation (tasks already
        known to need one).
      recorder: Samples the executed states for a video (:class:`rb.video.Recorder`; None: none recorded).
    """
    c = config or default_config()
    validate_config(c)
    plan_method = None if method is None else reorient_methods.method(method)
    if plan_method is None and not try_direct:
        raise ConfigError("run_task needs a method or try_direct")
    if ts.collision.name != c.robot_collision:
        raise ConfigError(
            f"the task scene's robot collides as {ts.collision.name!r}, the config's robot_collision is "
            f"{c.robot_collision!r}; build the scene with build_task_scene(..., collision=config.robot_collision)"
        )
    rng = np.random.default_rng(seed)
    q_start = start_configuration(ts.gripper, c)
    d = ts.new_data(q_start)
    run = task_execution.TaskRun(ts, d, Suction(ts.world), c, Path(out) if out is not None else None, recorder=recorder)
    run.contacts = execute_lib.ContactMonitor(run.m, ts.world.object_geoms[ts.target])
    run.picture("initial", ("overview", "pile"))
    place_offset = shelf.OPENING_DIRECTION * c.primitives.preplace_distance
    goal_pose = ts.goal.goal_pose
    failure = stage = direct_stage = ""
    placed = False
    n_reoriented = 0  # reorientations executed
    reorient_success: bool | None = None
    reorient_planning: float | None = None
    rest: drops.RestAgreement | None = None
    screened: bool | None = None
    rrt_times: list[float] = []
    plan = None
    with task_execution.PlanningClock(run):
        T0 = run.target_pose()
        ctx, heightmap = _context(run, rng, T0)
        goal = goal_grasps(ts, d, rng, c.grasps)
        if try_direct and len(goal):
            plan = transport.plan_transport(ctx, T0, goal_pose, goal, place_offset, q_start, q_seed=HOME_Q)
    direct = plan is not None
    if try_direct and not direct and len(goal) and c.diagnose:
        # Its own generator: the diagnosis must not change what the reorientation then finds.
        direct_stage = transport.furthest_stage(
            transport.diagnose_transport(
                ctx, T0, goal_pose, goal, place_offset, HOME_Q, np.random.default_rng([seed, 1])
            )
        )
    if plan is not None:
        failure = task_execution.execute_transport(run, ctx, plan, goal_pose, place_offset, "place")
        placed = not failure
        stage = "place_suction" if failure else ""
    elif not len(goal):
        failure, stage = "no grasp is visible on the goal pose", "no_goal_grasp"
        direct_stage = "no_goal_grasp" if try_direct else ""
    elif plan_method is None:
        failure, stage = f"direct pick-and-place did not plan (furthest stage: {direct_stage or '?'})", "direct"
    else:
        T_now, hm_now, q_now = T0, heightmap, q_start
        for attempt in range(reorient_methods.max_reorientations(str(method), c.methods)):
            again = f"reorientation {attempt + 1}: " if attempt else ""
            if attempt:
                # The regrasp failed, and the object rests in the free area now: plan another reorientation from
                # there, in a fresh scene.
                rrt_times += ctx.rrt_times
                run.n_checks += ctx.checker.n_checks
                with task_execution.PlanningClock(run):
                    ctx, hm_now = _context(run, rng, T_now)
            job = reorient_methods.ReorientJob(
                ts=ts,
                heightmap=hm_now,
                scene_heightmap=raycast.heightmap(run.m, d),
                T_world_obj=T_now,
                goal=goal,
                pick_grasps=lambda n: pick_grasps(ts, d, rng, c.grasps, n),
                place_offset=place_offset,
                q_start=q_now,
                rng=rng,
                config=c.methods,
                primitives_config=c.primitives,
            )
            t0 = time.perf_counter()
            with task_execution.PlanningClock(run):
                choice = plan_method(ctx, job)
            reorient_planning = (reorient_planning or 0.0) + time.perf_counter() - t0
            reason = f"no {method} reorientation could be planned"
            if isinstance(choice, reorient_methods.NoReorientation):
                reason = choice.reason
                if not attempt:
                    failure, stage, screened = choice.reason, choice.stage, choice.screened
                choice = None
            elif choice is not None and choice.selection is not None and run.out is not None:
                from rb import selection

                suffix = f"_{attempt + 1}" if attempt else ""  # a later reorientation's files beside the first's
                picture, data = Path("selection.png"), Path(selection.DATA_FILE)
                run.pictures.append(
                    selection.write_picture(
                        choice.selection, hm_now, run.out / picture.with_stem(picture.stem + suffix), choice.poses_tried
                    )
                )
                record = selection.SelectionRecord.of(
                    choice.selection, str(ts.task), ts.gripper.name, choice.poses_tried, choice.pose
                )
                # The same as data, for `rb view`.
                run.pictures.append(record.save(run.out / data.with_stem(data.stem + suffix)))
            if choice is None:
                if attempt:  # the task failed at the regrasp before; say why no further reorientation helped
                    failure = f"{failure}; {again}{reason}"
                elif not stage:
                    failure, stage = reason, "reorient_plan"
                break
            screened = choice.screened
            above = np.array([0.0, 0.0, c.primitives.reorient_above])
            failure = task_execution.execute_transport(run, ctx, choice.transport, choice.pose, above, "reorient")
            if failure:
                failure, stage = f"{again}{failure}", "reorient_suction"
                break
            n_reoriented += 1
            run.extra_time += task_execution.settle_target(run)
            run.picture("reoriented" if not attempt else f"reoriented_{attempt + 1}")
            rrt_times += ctx.rrt_times
            run.n_checks += ctx.checker.n_checks
            T1 = run.target_pose()
            if rest is None:  # the first reorientation's, the one put down from the pile
                rest = drops.rest_agreement(ts.target_class, choice.pose, T1, run.released["reorient"])
            with task_execution.PlanningClock(run):
                # Committed now (the object was moved): search the regrasp harder, and keep only the put
                # plans that were found (a put that failed with less IK effort may succeed now).
                found_puts: dict[bytes, primitives.PutPlan | None] = {
                    k: v for k, v in ctx.put_cache.items() if v is not None
                }
                ctx, _ = _context(run, rng, T1, found_puts, c.regrasp_ik_restarts)
                plan = transport.plan_transport(
                    ctx, T1, goal_pose, goal, place_offset, run.q_plan(), list(choice.place_order), HOME_Q
                )
                if plan is None and c.regrasp_retry_restarts > c.regrasp_ik_restarts:
                    ctx = ctx.with_restarts(c.regrasp_retry_restarts)
                    plan = transport.plan_transport(
                        ctx, T1, goal_pose, goal, place_offset, run.q_plan(), list(choice.place_order), HOME_Q
                    )
            reorient_success = plan is not None
            if plan is None:
                failure = f"{again}regrasp: no goal grasp could be planned on the reoriented object"
                stage = "regrasp_plan"
                T_now, q_now = T1, run.q_plan()
                continue
            failure = task_execution.execute_transport(run, ctx, plan, goal_pose, place_offset, "place")
            placed = not failure
            stage = "place_suction" if failure else ""
            break
    reoriented = n_reoriented > 0
    rrt_times += ctx.rrt_times
    run.n_checks += ctx.checker.n_checks
    if placed:
        run.hold(c.final_hold)
        run.extra_time += c.final_hold
    pts = object_registry.load(ts.target_class).points()
    score = metric.evaluate_placement(pts, run.target_pose(), goal_pose)
    if placed and not score.success and not failure:
        failure, stage = f"placed off the goal (ADD-S {100 * score.adds:.1f} cm)", "placed_off_goal"
    contacts = run.contacts
    if contacts.steps and not failure:
        failure, stage = f"the robot touched the scene ({contacts.summary()})", "execution_contact"
    run.picture("final", ("overview", "shelf"))
    carry = [mo for mo in run.motions if mo.name in CARRY_MOTIONS]
    return TaskResult(
        task=str(ts.task),
        gripper=ts.gripper.name,
        method=method,
        target_class=ts.target_class,
        direct=direct,
        direct_stage=direct_stage,
        reoriented=reoriented,
        reorientations=n_reoriented,
        reorient_success=reorient_success,
        placed=placed,
        adds=score.adds if placed else float("inf"),
        adds_auc=score.auc if placed else 0.0,
        success=placed and score.success and contacts.steps == 0,
        adds_success=placed and score.success,
        planning_time=run.planning_time,
        execution_time=sum(mo.execution_time for mo in run.motions) + run.extra_time,
        trajectory_length=sum(mo.length for mo in run.motions),
        reorient_planning_time=reorient_planning,
        reorient_execution_time=sum(mo.execution_time for mo in carry) if reoriented else None,
        reorient_trajectory_length=sum(mo.length for mo in carry if mo.name in CARRY_LENGTH_MOTIONS)
        if reoriented
        else None,
        reorient_screened=screened,
        rest=rest,
        robot_contacts=contacts.steps,
        contact_pairs=contacts.summary(),
        n_checks=run.n_checks,
        arm_motion_times=tuple(rrt_times),
        motions=tuple(run.motions),
        failure_stage=stage if failure else "",
        failure=failure,
        pictures=tuple(run.pictures),
    )


def result_to_json(result: TaskResult) -> dict:
    """A JSON-serialisable dict of a task result (for files; code passes :class:`TaskResult` around)."""
    raw = dataclasses.asdict(result)
    raw["pictures"] = [str(p) for p in result.pictures]
    raw["adds"] = None if not np.isfinite(result.adds) else result.adds
    if result.rest is not None:  # its poses (predicted, planned, actual, released) are arrays
        raw["rest"] = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in raw["rest"].items()}
    return raw


# The result table's columns: (heading, width (< 0: left-aligned), what it shows); the legend under the table is
# made from the same entries, so that a column and its explanation cannot drift apart.
RESULT_COLUMNS: tuple[tuple[str, int, str], ...] = (
    ("task", -16, "SEED:FACE:INDEX"),
    ("gripper", -8, ""),
    ("target", -20, ""),
    ("direct", 6, "direct pick-and-place planned"),
    ("reor.", 5, "after the reorientation a goal grasp planned (-: no reorientation executed)"),
    ("placed", 6, "a place motion was executed"),
    ("AUC", 5, "ADD-S AUC of the final pose against the goal over 0-10 cm"),
    ("ok", 3, f"success (AUC > {metric.SUCCESS_AUC:g} and no robot contact)"),
    ("plan s", 6, "planning wall time"),
    ("exec s", 6, "simulated execution time of the motions and of settling"),
    ("traj rad", 8, "joint-space length of the executed motions (sum |dq|)"),
)


def _row(cells: tuple[str, ...]) -> str:
    """One line of the result table: the cells at their columns' widths."""
    return " ".join(f"{c:<{-w}}" if w < 0 else f"{c:>{w}}" for c, (_, w, _) in zip(cells, RESULT_COLUMNS, strict=True))


def format_results(results: list[TaskResult]) -> str:
    """A plain-text table of task results, a summary line, and a legend of the columns."""
    head = _row(tuple(h for h, _, _ in RESULT_COLUMNS)) + "  failure"
    lines = [head, "-" * len(head)]
    for r in results:
        reo = "-" if r.reorient_success is None else ("yes" if r.reorient_success else "no")
        cells = (
            r.task,
            r.gripper,
            r.target_class,
            str(r.direct),
            reo,
            str(r.placed),
            f"{r.adds_auc:.3f}",
            "yes" if r.success else "no",
            f"{r.planning_time:.2f}",
            f"{r.execution_time:.2f}",
            f"{r.trajectory_length:.2f}",
        )
        lines.append(f"{_row(cells)}  {r.failure}")
    n = len(results)
    if n:
        ok = sum(r.success for r in results)
        lines.append(f"success {ok}/{n}; direct {sum(r.direct for r in results)}/{n}")
    legend = "; ".join(f"{h}: {what}" for h, _, what in RESULT_COLUMNS if what)
    lines += textwrap.wrap(f"columns: {legend}", width=len(head), subsequent_indent="  ")
    return "\n".join(lines)
