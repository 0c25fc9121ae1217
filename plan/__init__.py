"""CPU motion planning: IK of the suction TCP, collision checking on a planning model, OMPL RRT-Connect.

Free of JAX (planning must not pay JAX start-up).
"""

from plan.collision import CollisionChecker, CollisionReport
from plan.ik import IKResult, IKSolver
from plan.planner import MotionPlanner, PlanResult, PlanStatus, path_length
from plan.planning_scene import Box, PlanningScene, build_planning_spec, pile_heightmap
from plan.self_collision_pairs import SelfCollision, derive_self_collision, self_collision, write_self_collision_files

__all__ = [
    "Box",
    "CollisionChecker",
    "CollisionReport",
    "IKResult",
    "IKSolver",
    "MotionPlanner",
    "PlanResult",
    "PlanStatus",
    "PlanningScene",
    "SelfCollision",
    "build_planning_spec",
    "derive_self_collision",
    "path_length",
    "pile_heightmap",
    "self_collision",
    "write_self_collision_files",
]
