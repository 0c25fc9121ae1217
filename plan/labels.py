"""Labels of the learned scorers, computed with the planner's own tools (IK + collision checking, no JAX).

Reorientable (the paper's Sec. IV-B): for a grasp on the object in the pile and a reorientation candidate,
graspable / placable / reorientable and the trajectory length, with the primitives the pipeline executes.

Pickable (the paper's Sec. IV-B): an object settled at pose T_world_obj is pickable for a set of goal-feasible
grasps (T_obj_tcp, the grasps that can place it at the goal) if one of them is reachable, by one of
:data:`PICKABLE_CHECKS` (``check`` in :func:`default_config`):

* ``approach`` (the original's test, and that of the shipped scorers' data): IK (free yaw about the suction axis) at
  the pre-grasp ``pregrasp`` metres back along the suction axis and at ``n_steps`` approach steps of ``step`` metres
  towards the surface, each solution collision-free against table, pile and shelf (and the object itself, except
  within ``contact_skip`` of the surface, where the cup touches it);
* ``regrasp``: what the regrasp after a reorientation needs, without its RRT queries (:func:`regrasp_label`): the
  pick (pre-grasp, approach, lift with the object attached) and the put at the goal (pre-place 0.3 m out of the
  opening, insertion) with one yaw about the suction axis;
* ``regrasp_plan``: the regrasp as the pipeline plans it, RRT-Connect queries included.
"""

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from ml_collections import ConfigDict

from plan.planning_scene import PlanningScene
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, CollisionModel
from sim.grippers import GripperSpec

if TYPE_CHECKING:
    from plan.primitives import MotionContext
from rbcore.geometry import pose_mul, rotate

_AWAY = (10.0, 0.0, -5.0, 1.0, 0.0, 0.0, 0.0)  # where the target waits until a pose is labelled

PICKABLE_CHECKS = ("approach", "regrasp", "regrasp_plan")


def default_config() -> ConfigDict:
    """The pickable test (``check``: :data:`PICKABLE_CHECKS`) and the approach test's geometry (the original's:
    10 cm pre-grasp, 5 steps of 2 cm).

    The default is ``"regrasp"``: the whole regrasp transport to the goal screened (pick, lift, put on the shelf),
    which agrees with planning it (``"regrasp_plan"``, RRTs included) on almost every sample without its RRT queries,
    where the original's ``"approach"`` test calls many poses pickable that a regrasp cannot use (docs/BENCHMARKS.md,
    "The learned method on the task set", "Not done yet", new labels)."""
    c = ConfigDict()
    c.check = "regrasp"
    c.pregrasp = 0.10
    c.n_steps = 5
    c.step = 0.02
    c.contact_skip = 0.02
    c.margin = 0.005
    c.ik_restarts = 3
    c.max_grasps = 30
    return c


@dataclass(frozen=True)
class PickableLabel:
    """Outcome for one settled pose.

    Attributes:
      pickable: A goal grasp is reachable.
      grasp: Index of the first reachable grasp, -1 if none.
      q: (n_steps + 1, 7) joint path from the pre-grasp to contact, or None.
    """

    pickable: bool
    grasp: int
    q: np.ndarray | None


class PickableLabeller:
    """Labels settled poses of one target class in one scene.

    Args:
      gripper: Gripper variant.
      target_class: Class of the settled object.
      heightmap: (128, 128) pile heightmap *without* the target.
      config: :func:`default_config`.
      shelf_config: The scene's shelf (:func:`sim.shelf.default_config` if None).
      collision: The robot's collision model (:mod:`sim.collision_models`), the execution world's.
    """

    def __init__(
        self,
        gripper: GripperSpec,
        target_class: str,
        heightmap: np.ndarray,
        config: ConfigDict | None = None,
        shelf_config: ConfigDict | None = None,
        collision: CollisionModel = COLLISION_MODELS[DEFAULT_COLLISION_MODEL],
    ):
        from plan.primitives import MotionContext

        self.config = config or default_config()
        scene = PlanningScene(
            gripper=gripper,
            heightmap=heightmap,
            target_class=target_class,
            T_world_target=np.array(_AWAY),
            shelf_config=shelf_config,
            collision=collision,
        )
        # The scene's motion stack; only its checker and IK are used, with the generator each label() call brings.
        ctx = MotionContext.for_scene(scene, np.random.default_rng(0), margin=self.config.margin)
        self.checker, self.ik = ctx.checker, ctx.ik
        self._pose = np.zeros(7)

    def waypoints(self, T_world_tcp: np.ndarray) -> np.ndarray:
        """TCP poses (n_steps + 1, 7): the pre-grasp, then each approach step, the last at contact."""
        c = self.config
        axis = rotate(T_world_tcp[3:], np.array([0.0, 0.0, 1.0]))
        back = c.pregrasp - c.step * np.arange(c.n_steps + 1)
        back[-1] = max(back[-1], 0.0)
        poses = np.repeat(T_world_tcp[None], len(back), axis=0)
        poses[:, :3] -= back[:, None] * axis
        return poses

    def label(
        self, T_world_obj: np.ndarray, T_obj_tcp: np.ndarray, rng: np.random.Generator, q_seed: np.ndarray
    ) -> PickableLabel:
        """Labels one settled pose (7,) against goal grasps T_obj_tcp (K, 7)."""
        c = self.config
        self._pose = np.asarray(T_world_obj, dtype=float)
        self.checker.set_target_pose(self._pose)
        for k, grasp in enumerate(np.asarray(T_obj_tcp)[: c.max_grasps]):
            path = self._reach(pose_mul(T_world_obj, grasp), rng, q_seed)
            if path is not None:
                return PickableLabel(True, k, path)
        return PickableLabel(False, -1, None)

    def _valid(self, margin: float | None, q: np.ndarray) -> bool:
        return self.checker.is_valid(q, margin=margin)

    def _reach(self, T_world_tcp: np.ndarray, rng: np.random.Generator, q_seed: np.ndarray) -> np.ndarray | None:
        c = self.config
        wps = self.waypoints(T_world_tcp)
        dist_to_surface = c.pregrasp - c.step * np.arange(len(wps))
        q = np.asarray(q_seed, dtype=float)
        path = []
        for i, wp in enumerate(wps):
            near = dist_to_surface[i] < c.contact_skip - 1e-9
            if near:
                self.checker.set_target_pose(None)
            try:
                r = self.ik.solve(
                    wp,
                    q_init=q,
                    rng=rng,
                    free_yaw=True,
                    max_restarts=c.ik_restarts if i == 0 else 0,
                    accept=functools.partial(self._valid, 0.0 if near else None),
                )
            finally:
                if near:
                    self.checker.set_target_pose(self._pose)
            if not r.converged:
                return None
            q = r.q
            path.append(q)
        return np.asarray(path)


def regrasp_label(
    ctx: "MotionContext",
    T_world_obj: np.ndarray,
    T_obj_tcp: np.ndarray,
    T_world_goal: np.ndarray,
    offset: np.ndarray,
    q_start: np.ndarray,
    plan: bool = False,
) -> bool:
    """Whether a settled object can be regrasped with one goal grasp and put at the goal, as the pipeline does it.

    Args:
      ctx: Planning context of the scene (target class = the object; the shelf and its row); put plans are cached
        in it, so the goal side is planned once per grasp for all the settled poses of a scene.
      T_world_obj: (7,) the settled object.
      T_obj_tcp: (7,) the goal grasp (object frame; the yaw about the suction axis is chosen at the put).
      T_world_goal: (7,) the goal pose.
      offset: (3,) world offset of the pre-place from the goal pose.
      q_start: (7,) the arm's configuration (RRT start; IK seed).
      plan: Also plan the two RRT-Connect queries (reach the pre-grasp, carry to the pre-place); without, only
        the waypoints and straight lines (:func:`plan.transport.screen_transport`).
    """
    from plan import transport

    if plan:
        one = _one_grasp(T_obj_tcp)
        done = transport.plan_transport(ctx, T_world_obj, T_world_goal, one, offset, q_start, q_seed=q_start)
        return done is not None
    found = transport.screen_transport(ctx, T_world_obj, T_world_goal, T_obj_tcp, offset, q_start)
    return next(found, None) is not None


def _one_grasp(T_obj_tcp: np.ndarray):
    """A :class:`plan.grasps.GraspSet` of one grasp (7,) (point and normal from its pose)."""
    from plan.grasps import GraspSet

    T = np.asarray(T_obj_tcp, dtype=float)
    return GraspSet(
        points=T[None, :3],
        normals=-rotate(T[3:], np.array([0.0, 0.0, 1.0]))[None],
        T_obj_tcp=T[None],
        pixels=np.zeros((1, 2), int),
    )


@dataclass(frozen=True)
class ReorientableLabel:
    """Labels of one (grasp in the pile, reorientation candidate) pair.

    Attributes:
      graspable: The grasp on the object in the pile has a collision-free pre-grasp, approach and lift.
      placable: Holding the object by that grasp, the candidate pose has a collision-free pre-put and insertion.
      reorientable: The whole chain plans: reach (RRT-Connect), approach, lift, carry (RRT-Connect, object
        attached) to the pre-put above the candidate, insertion.
      length: Trajectory length sum |dq| (rad) of the chain where reorientable, else NaN.
    """

    graspable: bool
    placable: bool
    reorientable: bool
    length: float


def reorientable_label(
    ctx: "MotionContext",
    T_world_obj: np.ndarray,
    T_obj_tcp: np.ndarray,
    T_world_candidate: np.ndarray,
    q_start: np.ndarray,
    preput: float = 0.10,
) -> ReorientableLabel:
    """Labels one pair with the pipeline's own primitives (:mod:`plan.primitives`), yaw chosen at the pick.

    Args:
      ctx: Planning context of the scene (target class = the object; pile heightmap without it).
      T_world_obj: (7,) the object's pose in the pile.
      T_obj_tcp: (7,) the grasp (object frame; rotation about the suction axis free).
      T_world_candidate: (7,) the reorientation candidate pose.
      q_start: (7,) arm configuration the chain starts from.
      preput: Height (m) of the pre-put above the candidate.
    """
    from plan import primitives, transport

    offset = np.array([0.0, 0.0, preput])
    pick = primitives.plan_pick(ctx, T_world_obj, T_obj_tcp, q_start, free_yaw=True)
    grasp = pick.T_obj_tcp if pick is not None else T_obj_tcp
    put = primitives.plan_put(ctx, T_world_candidate, grasp, offset, q_start, free_yaw=pick is None)
    if pick is None or put is None:
        return ReorientableLabel(pick is not None, put is not None, False, float("nan"))
    plan = transport.plan_transport(
        ctx, T_world_obj, T_world_candidate, _one_grasp(grasp), offset, q_start, pick_first=True
    )
    if plan is None:
        return ReorientableLabel(True, True, False, float("nan"))
    return ReorientableLabel(True, True, True, plan.length)
