"""The shelf goal: a 3-level shelf whose top level holds a row of same-class objects and one free goal slot.

Two named layouts (:data:`LAYOUTS`, :func:`layout_config`); the shelf's opening faces -y (the robot side) in
both, its width runs along x, and objects stand in their canonical upright orientation turned about z so that
the requested face looks out of the opening. Faces are axes of the object frame: ``front`` = +x, ``left`` = +y,
``right`` = -y.

* ``original`` (the default): the original work's layout (its public code; the paper gives none). The shelf
  (0.25 m deep x 0.6 m wide, 0.3 m clear per level, 1 cm boards) is centred at (0, 0.7), so its opening edge
  lies at y = 0.575 and the top level's floor ~0.63 m above the table. The row stands at the *back* of the top
  level: slots ``gap`` apart are tiled from the -x side wall towards +x, and in depth from the back wall
  towards the opening (several ranks when the object is thin enough); the goal slot is drawn at random among
  the front rank's slots, and every slot before it (the columns on its -x side, and the ranks behind it) holds
  a row object; the slots on its +x side stay empty.
* ``compact``: this project's first layout, nearer the arm (centre (0.25, 0.55)). ``neighbours`` objects stand
  ``gap`` apart from the +x wall towards -x and the goal slot is the next one; the row stands ``front_gap``
  behind the opening's edge. A goal slot jammed against a side wall leaves no room for the gripper body and
  wrist beside it, and the low-x end of the level lies beside the robot base, where the arm reaches the shelf
  only folded, so the rest of the level is left open.
"""

import functools
from dataclasses import dataclass

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import SceneError, unknown
from rbcore.geometry import axis_angle_to_quat, quat_mul, quat_normalize, rotate
from sim import objects as object_registry
from sim.robot import STATIC_BITS

FACES = ("front", "right", "left")
_FACE_AXES = {"front": (1.0, 0.0, 0.0), "left": (0.0, 1.0, 0.0), "right": (0.0, -1.0, 0.0)}
OPENING_DIRECTION = np.array([0.0, -1.0, 0.0])


ROW_MODES = ("random_slot", "wall_packed")


def default_config() -> ConfigDict:
    """The ``original`` layout: shelf geometry (metres) and how the row is filled."""
    c = ConfigDict()
    c.layout = "original"
    c.center = (0.0, 0.7)
    c.depth = 0.25
    c.width = 0.6
    c.level_height = 0.31  # board to board: 0.3 m clear + a 1 cm board
    c.n_levels = 3
    c.board = 0.01
    c.goal_level = 2
    c.row = "random_slot"  # see ROW_MODES and the module docstring
    c.gap = 0.01  # m between neighbouring slots (and to the side wall)
    c.back_gap = 0.005
    c.front_gap = None  # m from the opening's edge to the row's front; None: the row stands at the back
    c.neighbours = 3  # wall_packed: row objects between the +x side wall and the goal slot
    return c


def compact_config() -> ConfigDict:
    """The ``compact`` layout (this project's first): nearer the arm, a short row packed from the +x wall."""
    c = default_config()
    c.layout = "compact"
    c.center = (0.25, 0.55)
    c.level_height = 0.3
    c.row = "wall_packed"
    c.gap = 0.002
    c.back_gap = 0.01
    c.front_gap = 0.03
    return c


LAYOUTS = {"original": default_config, "compact": compact_config}


def layout_config(name: str) -> ConfigDict:
    """The config of a named layout (:data:`LAYOUTS`); raises SceneError listing them for an unknown name."""
    if name not in LAYOUTS:
        raise SceneError(unknown("shelf layout", name, LAYOUTS))
    return LAYOUTS[name]()


@dataclass(frozen=True)
class ShelfGoal:
    """A goal on the shelf.

    Attributes:
      class_name: Object class stored in the row.
      face: Which object face looks out of the opening.
      goal_pose: (7,) T_world_obj of the free goal slot.
      row_poses: (k, 7) poses of the k row objects already on the shelf.
    """

    class_name: str
    face: str
    goal_pose: np.ndarray
    row_poses: np.ndarray


def _inner(c: ConfigDict) -> tuple[float, float, float, float]:
    cx, cy = c.center
    t = c.board
    return cx - c.width / 2 + t, cx + c.width / 2 - t, cy - c.depth / 2, cy + c.depth / 2 - t


def add_shelf(spec: mujoco.MjSpec, config: ConfigDict | None = None) -> list[str]:
    """Adds the shelf's boards, sides and back as static boxes; returns their geom names."""
    c = config or default_config()
    cx, cy = c.center
    t = c.board
    h = c.level_height * c.n_levels
    boxes: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {}
    for k in range(c.n_levels + 1):
        z = min(max(k * c.level_height, t / 2), h - t / 2)
        boxes[f"shelf/board{k}"] = ((cx, cy, z), (c.width / 2, c.depth / 2, t / 2))
    boxes["shelf/side-x"] = ((cx - c.width / 2 + t / 2, cy, h / 2), (t / 2, c.depth / 2, h / 2))
    boxes["shelf/side+x"] = ((cx + c.width / 2 - t / 2, cy, h / 2), (t / 2, c.depth / 2, h / 2))
    boxes["shelf/back"] = ((cx, cy + c.depth / 2 - t / 2, h / 2), (c.width / 2, t / 2, h / 2))
    for name, (pos, half) in boxes.items():
        spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(half),
            pos=list(pos),
            rgba=[0.75, 0.6, 0.4, 1.0],
            contype=STATIC_BITS[0],
            conaffinity=STATIC_BITS[1],
        )
    return list(boxes)


@functools.cache
def _extent_points(class_name: str) -> np.ndarray:
    """Surface samples and collision-hull vertices (n, 3) in the object frame: what must fit the slot."""
    obj = object_registry.load(class_name)
    return np.concatenate([obj.points(), obj.hull_vertices()], axis=0)


def goal_orientation(class_name: str, face: str) -> np.ndarray:
    """Quaternion (4,) of the class's upright orientation turned so that ``face`` looks out of the opening."""
    if face not in FACES:
        raise SceneError(unknown("goal face", face, FACES))
    obj = object_registry.load(class_name)
    up = np.asarray(obj.upright_quat, dtype=float)
    axis = rotate(up, np.array(_FACE_AXES[face]))
    if np.hypot(axis[0], axis[1]) < 1e-6:
        raise SceneError(f"face {face!r} of {class_name} points vertically when upright; choose another face")
    yaw = np.arctan2(OPENING_DIRECTION[1], OPENING_DIRECTION[0]) - np.arctan2(axis[1], axis[0])
    return quat_normalize(quat_mul(axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw), up))


def shelf_goal(
    class_name: str, face: str, config: ConfigDict | None = None, rng: np.random.Generator | None = None
) -> ShelfGoal:
    """The goal slot and the row of same-class objects for a class and face on the configured level.

    Args:
      class_name: Object class of the row.
      face: Goal face (:data:`FACES`).
      config: :func:`default_config` if None.
      rng: Draws the goal slot of a ``random_slot`` row (None: the middle slot of the front rank); unused by
        ``wall_packed``.
    """
    c = config or default_config()
    if c.row not in ROW_MODES:
        raise SceneError(unknown("shelf row mode", c.row, ROW_MODES))
    q = goal_orientation(class_name, face)
    pts = rotate(q, _extent_points(class_name))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    x0, x1, y0, y1 = _inner(c)
    floor = c.goal_level * c.level_height + c.board / 2
    if hi[2] - lo[2] > c.level_height - c.board:
        raise SceneError(f"{class_name} ({hi[2] - lo[2]:.3f} m tall with face {face}) does not fit a shelf level")
    y = y1 - c.back_gap - hi[1] if c.front_gap is None else min(y0 + c.front_gap - lo[1], y1 - c.back_gap - hi[1])
    z = floor - lo[2] + 1e-3
    step = (hi[0] - lo[0]) + c.gap
    if c.row == "wall_packed":
        xs = (x1 - c.gap - hi[0] - step * np.arange(int(c.neighbours) + 1))[::-1]  # low x (goal slot) first
        xs = xs[xs + lo[0] >= x0 + c.gap]
        if xs.size < 1:
            raise SceneError(f"{class_name} with face {face} does not fit the shelf width {c.width} m")
        poses = np.array([[x, y, z, *q] for x in xs])
        return ShelfGoal(class_name=class_name, face=face, goal_pose=poses[0], row_poses=poses[1:])
    n_cols = int(np.floor((x1 - x0 - c.gap - (hi[0] - lo[0])) / step + 1e-9)) + 1
    xs = x0 + c.gap - lo[0] + step * np.arange(max(n_cols, 0))
    if xs.size < 1 or y + lo[1] < y0:
        raise SceneError(f"{class_name} with face {face} does not fit the shelf level ({c.width} x {c.depth} m)")
    if c.front_gap is None:  # ranks from the back wall towards the opening, as many as fit the depth
        depth_step = (hi[1] - lo[1]) + c.gap
        n_ranks = int(np.floor((y + lo[1] - y0) / depth_step + 1e-9)) + 1
    else:
        depth_step, n_ranks = 0.0, 1
    ys = y - depth_step * np.arange(n_ranks)  # back rank first
    col = len(xs) // 2 if rng is None else int(rng.integers(len(xs)))
    slots = [(i, r) for i in range(col) for r in range(n_ranks)] + [(col, r) for r in range(n_ranks - 1)]
    goal_pose = np.array([xs[col], ys[-1], z, *q])
    row = np.array([[xs[i], ys[r], z, *q] for i, r in slots]).reshape(-1, 7)
    return ShelfGoal(class_name=class_name, face=face, goal_pose=goal_pose, row_poses=row)
