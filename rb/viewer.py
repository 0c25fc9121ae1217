"""A browser viewer of a task (``rb view``): the world in 3-D with `viser <https://viser.studio>`_, a run's
reorientation candidates coloured by score, and its executed trajectory under a time slider.

The scene is converted first, without viser, into plain nodes (:class:`SceneNodes`): one frame per body that has
drawn geoms, at the body's pose, and under it one triangle mesh per drawn geom at the geom's pose in the body (mesh
geoms from the model's mesh data, primitives as generated meshes). A body's drawn geoms are its visual ones (groups
0-2) or, when it has none (the Panda's links), its collision ones; geoms of alpha 0 are hidden. Then :func:`serve`
puts the nodes into a viser server; moving the time slider sets the model's qpos to that frame, runs
``mj_kinematics`` and moves every body frame.

A run's folder (``rb run --out DIR``) may hold:

* ``trajectory.npz``: the executed states (:class:`rb.video.Trajectory`: ``time`` (T,) simulated seconds, ``qpos``
  (T, nq) of the task world's model, ``stage`` (T,) index into ``stages``);
* ``selection.npz``: the learned selection (:class:`rb.selection.SelectionRecord`).

Without a run, the task's initial state is shown (the arm at the pipeline's start,
:func:`rb.pipeline.start_configuration`).
"""

from __future__ import annotations

import importlib.util
import threading
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
import trimesh

from rb.selection import DATA_FILE as SELECTION_FILE
from rb.selection import SelectionRecord, position_scores
from rb.video import TRAJECTORY_FILE, Trajectory
from rbcore.errors import ConfigError, SceneError
from sim import render
from sim.task import TaskScene

if TYPE_CHECKING:
    import viser

INSTALL_VIEWER = 'pip install -e ".[viewer]"'
GOAL_RGBA = (0.2, 0.8, 0.3, 0.45)  # the goal pose: a translucent green copy of the target (its row hides its colour)
CHOSEN_RGBA = (1.0, 0.45, 0.0, 0.6)  # the chosen reorientation pose: a translucent orange copy of the target
CANDIDATE_POINT_SIZE = 0.02  # m, the dots of the candidate positions on the table
TRIED_AXES = 0.05  # m, the axes of the poses in trying order
FIRST_FRAME_TOLERANCE = 0.02  # m, how far a pile object may be from its pose in the task at a trajectory's start
INFINITE_PLANE_HALF = 2.5  # m, how far an infinite plane (size 0) is drawn
_GEOM = mujoco.mjtGeom


@dataclass(frozen=True)
class FrameNode:
    """A coordinate frame of the viewer's scene.

    Attributes:
      name: Node name in viser's scene tree (``/parent/child``: a child is posed in its parent's frame).
      pose: (7,) T_parent_frame.
      axes: Length (m) of the drawn axes; 0 draws none.
      label: Text shown at the frame ("" for none).
    """

    name: str
    pose: np.ndarray
    axes: float = 0.0
    label: str = ""


@dataclass(frozen=True)
class MeshNode:
    """A triangle mesh of the viewer's scene.

    Attributes:
      name: Node name (its parent frame is the name's prefix).
      vertices: (V, 3) float32 vertices in the mesh frame.
      faces: (F, 3) uint32 vertex indices.
      rgba: (4,) colour and opacity in [0, 1].
      pose: (7,) T_parent_mesh.
      geom: The model's geom it draws (a copy of one, for the goal and chosen poses).
      flat: Flat shading (primitives' few shared vertices would shade as blobs when smoothed).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    rgba: np.ndarray
    pose: np.ndarray
    geom: int
    flat: bool = False


@dataclass(frozen=True)
class PointsNode:
    """A point cloud of the viewer's scene.

    Attributes:
      name: Node name.
      points: (N, 3) positions (world frame).
      rgb: (N, 3) uint8 colours.
      size: Point size (m).
    """

    name: str
    points: np.ndarray
    rgb: np.ndarray
    size: float


@dataclass(frozen=True)
class SceneNodes:
    """Everything the viewer draws.

    Attributes:
      frames: Frames, parents before their children.
      meshes: Meshes, each under one of ``frames``.
      points: Point clouds.
      bodies: (nbody,) the frame name of each body of the model ("" for a body with nothing drawn).
    """

    frames: tuple[FrameNode, ...]
    meshes: tuple[MeshNode, ...]
    points: tuple[PointsNode, ...]
    bodies: tuple[str, ...]


@dataclass(frozen=True)
class TaskView:
    """What the viewer shows of a task.

    Attributes:
      ts: The task's world.
      trajectory: The frames under the time slider (one frame, the initial state, without a run).
      selection: The run's learned selection, or None.
    """

    ts: TaskScene
    trajectory: Trajectory
    selection: SelectionRecord | None = None


def frame_at(trajectory: Trajectory, t: float) -> int:
    """Index of a trajectory's last frame at or before ``t`` seconds (its first frame before its start)."""
    return int(np.clip(np.searchsorted(trajectory.time, t, side="right") - 1, 0, len(trajectory.time) - 1))


def require_viser() -> None:
    """Raises ConfigError saying how to install the viewer's extra when viser is not installed."""
    if importlib.util.find_spec("viser") is None:
        raise ConfigError(f"`rb view` needs the viser package, which is not installed: {INSTALL_VIEWER}")


def _node_name(name: str, fallback: str) -> str:
    """A MuJoCo name as one level of viser's scene tree (whose levels are separated by '/')."""
    return name.replace("/", ".") if name else fallback


def _pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    return np.concatenate([np.asarray(pos, dtype=float), np.asarray(quat, dtype=float)])


def drawn_geoms(m: mujoco.MjModel) -> np.ndarray:
    """Ids of the geoms the viewer draws: per body its visual geoms (groups 0-2), or its collision geoms (group 3)
    when it has no visual ones; never a geom of alpha 0."""
    out = []
    for b in range(m.nbody):
        geoms = np.flatnonzero((m.geom_bodyid == b) & (m.geom_rgba[:, 3] > 0))
        visual = geoms[m.geom_group[geoms] <= 2]
        out.append(visual if len(visual) else geoms[m.geom_group[geoms] == 3])
    return np.sort(np.concatenate(out)).astype(int)


def geom_rgba(m: mujoco.MjModel, g: int) -> np.ndarray:
    """(4,) colour of a geom: its material's when it has one, else its own."""
    mat = int(m.geom_matid[g])
    return np.array(m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g], dtype=float)


def geom_mesh(m: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray]:
    """A geom's surface as a triangle mesh in the geom's frame: vertices (V, 3) float32, faces (F, 3) uint32.

    Raises:
      SceneError: A geom type the viewer cannot draw (height fields, SDFs).
    """
    kind, size = int(m.geom_type[g]), np.asarray(m.geom_size[g], dtype=float)
    if kind == _GEOM.mjGEOM_MESH:
        mesh = int(m.geom_dataid[g])
        v0, nv = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
        f0, nf = int(m.mesh_faceadr[mesh]), int(m.mesh_facenum[mesh])
        return m.mesh_vert[v0 : v0 + nv].astype(np.float32), m.mesh_face[f0 : f0 + nf].astype(np.uint32)
    if kind == _GEOM.mjGEOM_BOX:
        tm = trimesh.creation.box(extents=2 * size)
    elif kind == _GEOM.mjGEOM_SPHERE:
        tm = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == _GEOM.mjGEOM_ELLIPSOID:
        tm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        tm.apply_scale(size)
    elif kind == _GEOM.mjGEOM_CAPSULE:  # size: radius, half-length of the axis (local z)
        tm = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    elif kind == _GEOM.mjGEOM_CYLINDER:
        tm = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    elif kind == _GEOM.mjGEOM_PLANE:  # size 0: infinite, drawn as a large square
        hx, hy = (s if s > 0 else INFINITE_PLANE_HALF for s in size[:2])
        v = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]], dtype=np.float32)
        return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    else:
        raise SceneError(f"the viewer cannot draw geom {g} ({m.geom(g).name!r}) of type {_GEOM(kind).name}")
    return np.asarray(tm.vertices, dtype=np.float32), np.asarray(tm.faces, dtype=np.uint32)


def body_poses(m: mujoco.MjModel, qpos: np.ndarray, d: mujoco.MjData | None = None) -> np.ndarray:
    """(nbody, 7) world poses of every body of ``m`` at ``qpos`` (nq,), by ``mj_kinematics`` on ``d`` (default: a
    scratch MjData)."""
    d = mujoco.MjData(m) if d is None else d
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    return np.concatenate([d.xpos, d.xquat], axis=1)


def world_nodes(m: mujoco.MjModel, qpos: np.ndarray, root: str = "/world") -> SceneNodes:
    """The drawn geoms of ``m`` at ``qpos`` (nq,): a frame per body that has any, at its pose, and a mesh per geom.

    Static geoms hang under the world body's frame, ``<root>/static``; body ``obj0/003_cracker_box`` is
    ``<root>/obj0.003_cracker_box``, its geoms ``<root>/obj0.003_cracker_box/<geom name>`` (``geom<id>``
    when unnamed).
    """
    poses = body_poses(m, qpos)
    geoms = drawn_geoms(m)
    bodies = [""] * m.nbody
    frames, meshes = [], []
    for b in np.unique(m.geom_bodyid[geoms]):
        bodies[b] = f"{root}/" + ("static" if b == 0 else _node_name(m.body(b).name, f"body{b}"))
        frames.append(FrameNode(bodies[b], poses[b]))
    for g in geoms:
        vertices, faces = geom_mesh(m, g)
        meshes.append(
            MeshNode(
                name=f"{bodies[m.geom_bodyid[g]]}/{_node_name(m.geom(g).name, f'geom{g}')}",
                vertices=vertices,
                faces=faces,
                rgba=geom_rgba(m, g),
                pose=_pose(m.geom_pos[g], m.geom_quat[g]),
                geom=int(g),
                flat=int(m.geom_type[g]) != _GEOM.mjGEOM_MESH,
            )
        )
    return SceneNodes(tuple(frames), tuple(meshes), (), tuple(bodies))


def object_copy(ts: TaskScene, pose: np.ndarray, name: str, rgba: Sequence[float]) -> tuple[FrameNode, list[MeshNode]]:
    """A copy of the target object at ``pose`` (7,) in one colour ``rgba`` (4,): a frame ``name`` and the target's
    drawn geoms under it."""
    m = ts.world.model
    body = ts.world.object_bodies[ts.target]
    meshes = []
    for g in drawn_geoms(m):
        if m.geom_bodyid[g] == body:
            vertices, faces = geom_mesh(m, g)
            local = _pose(m.geom_pos[g], m.geom_quat[g])
            name_g = f"{name}/{_node_name(m.geom(g).name, f'geom{g}')}"
            meshes.append(MeshNode(name_g, vertices, faces, np.array(rgba, dtype=float), local, int(g)))
    return FrameNode(name, np.asarray(pose, dtype=float)), meshes


def selection_nodes(ts: TaskScene, sel: SelectionRecord) -> tuple[list[FrameNode], list[MeshNode], PointsNode]:
    """A run's selection: the candidate positions as dots on the table coloured by their best score (the colours of
    :func:`sim.render.colormap` over 0-1, as in ``selection.png``), the chosen poses as numbered axes in trying order,
    and the one put down as a translucent orange copy of the target."""
    cells, best = position_scores(sel.candidate_poses, sel.candidate_scores)
    dots = PointsNode(
        "/selection/candidates",
        np.column_stack([cells, np.full(len(cells), CANDIDATE_POINT_SIZE)]),  # on the table, not in it
        render.colormap(best, vmin=0.0, vmax=1.0),
        CANDIDATE_POINT_SIZE,
    )
    frames = [FrameNode(f"/selection/tried/{k + 1}", p, TRIED_AXES, str(k + 1)) for k, p in enumerate(sel.poses)]
    chosen, meshes = object_copy(ts, sel.chosen, "/selection/chosen", CHOSEN_RGBA)
    return [*frames, chosen], meshes, dots


def scene_nodes(view: TaskView, frame: int = 0) -> SceneNodes:
    """Every node of a task view at a trajectory frame: the world, the goal (a translucent green copy of the target
    at the goal pose) and, with a run's selection, its candidates and chosen poses."""
    w = world_nodes(view.ts.world.model, view.trajectory.qpos[frame])
    goal, goal_meshes = object_copy(view.ts, view.ts.goal.goal_pose, "/goal", GOAL_RGBA)
    frames, meshes, points = [*w.frames, goal], [*w.meshes, *goal_meshes], []
    if view.selection is not None:
        sf, sm, dots = selection_nodes(view.ts, view.selection)
        frames, meshes, points = [*frames, *sf], [*meshes, *sm], [dots]
    return SceneNodes(tuple(frames), tuple(meshes), tuple(points), w.bodies)


def initial_trajectory(ts: TaskScene) -> Trajectory:
    """The one frame of a task's initial state: its objects where they lie and the arm at the pipeline's start."""
    from rb import pipeline

    d = ts.new_data(pipeline.start_configuration(ts.gripper))
    return Trajectory(np.zeros(1), d.qpos[None].copy(), np.zeros(1, dtype=int), ("initial",))


def result_files(folder: Path) -> tuple[Path | None, Path | None]:
    """(trajectory, selection) files of a run's folder, None for one it does not hold.

    Raises:
      ConfigError: The folder does not exist or holds neither file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"--result {folder}: no such folder; write one with `rb run --task SEED:FACE --out {folder}`")
    traj, sel = folder / TRAJECTORY_FILE, folder / SELECTION_FILE
    found = (traj if traj.is_file() else None, sel if sel.is_file() else None)
    if found == (None, None):
        raise ConfigError(
            f"--result {folder} holds neither {TRAJECTORY_FILE} nor {SELECTION_FILE}; is it an `rb run --out` folder?"
        )
    return found


def load_trajectory(path: Path, ts: TaskScene) -> Trajectory:
    """Reads ``trajectory.npz`` of a run of the task ``ts``.

    Raises:
      ConfigError: The file is unreadable or malformed, its qpos does not fit the task world's model, or its first
        frame does not hold the task's pile (a run of another task).
    """
    try:
        raw = Trajectory.load(path)
    except KeyError as e:
        raise ConfigError(f"{path} is not a trajectory file: {e.args[0]}") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ConfigError(f"{path} cannot be read as a trajectory file: {type(e).__name__}: {e}") from None
    time, qpos, stage, stages = (
        np.asarray(raw.time, dtype=float),
        np.asarray(raw.qpos, dtype=float),
        raw.stage,
        raw.stages,
    )
    if (raw.task and raw.task != str(ts.task)) or (raw.gripper and raw.gripper != ts.gripper.name):
        raise ConfigError(
            f"{path} was written for task {raw.task or '?'} with the {raw.gripper or '?'} gripper, not {ts.task} "
            f"with the {ts.gripper.name} gripper"
        )
    n = len(time)
    nq = ts.world.model.nq
    if time.ndim != 1 or n == 0 or qpos.ndim != 2 or qpos.shape[0] != n or stage.shape != (n,):
        raise ConfigError(
            f"{path}: expected time (T,), qpos (T, nq) and stage (T,) with T >= 1, got shapes {time.shape}, "
            f"{qpos.shape} and {stage.shape}"
        )
    if qpos.shape[1] != nq:
        raise ConfigError(
            f"{path}: qpos has {qpos.shape[1]} columns, the world of task {ts.task} ({ts.gripper.name}) has nq = {nq}: "
            "it was written for another task"
        )
    if not np.issubdtype(stage.dtype, np.integer) or stage.min() < 0 or stage.max() >= len(stages):
        raise ConfigError(f"{path}: stage must index into its {len(stages)} stages")
    if np.any(np.diff(time) < 0) or not np.all(np.isfinite(qpos)):
        raise ConfigError(f"{path}: time must not decrease and qpos must be finite")
    adr = ts.world.object_qpos_adr[: len(ts.pile.classes)]
    off = np.linalg.norm(qpos[0, adr[:, None] + np.arange(3)] - ts.pile.poses[:, :3], axis=1)
    if off.max() > FIRST_FRAME_TOLERANCE:
        raise ConfigError(
            f"{path} does not start from the pile of task {ts.task} (object {int(off.argmax())} lies "
            f"{100 * off.max():.0f} cm from its pose): it was written for another task"
        )
    return Trajectory(time, qpos, stage.astype(int), stages, raw.task, raw.gripper)


def load_selection(path: Path, ts: TaskScene) -> SelectionRecord:
    """Reads ``selection.npz`` of a run; ConfigError when it was written for another task or gripper."""
    sel = SelectionRecord.load(path)
    if sel.task != str(ts.task) or sel.gripper != ts.gripper.name:
        raise ConfigError(
            f"{path} was written for task {sel.task} with the {sel.gripper} gripper, not {ts.task} with "
            f"{ts.gripper.name}; pass --task {sel.task} --gripper {sel.gripper}"
        )
    return sel


def load_view(ts: TaskScene, files: tuple[Path | None, Path | None] | None = None) -> TaskView:
    """The view of a task and, with ``files`` (:func:`result_files`), of its run; every file is checked here."""
    traj, sel = files or (None, None)
    return TaskView(
        ts,
        load_trajectory(traj, ts) if traj is not None else initial_trajectory(ts),
        load_selection(sel, ts) if sel is not None else None,
    )


def _camera(view: str = "overview") -> tuple[np.ndarray, np.ndarray]:
    """(position, look-at) of the viewer's initial camera: the named view of :data:`sim.render.VIEWS` (a MuJoCo
    free camera: azimuth and elevation of its line of sight)."""
    v = render.VIEWS[view]
    az, el = np.radians(v.azimuth), np.radians(v.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    lookat = np.asarray(v.lookat, dtype=float)
    return lookat - v.distance * forward, lookat


class Viewer:
    """A running viser server showing a :class:`TaskView` (made by :func:`serve`).

    Attributes:
      server: The viser server.
      view: What it shows.
      nodes: The nodes it was built from.
      frames: Node name -> handle of every frame (body frames among them).
      slider: The time slider (None for a one-frame trajectory).
      stage: The text field naming the stage of the frame shown (None with no slider).
    """

    def __init__(self, server: viser.ViserServer, view: TaskView, nodes: SceneNodes) -> None:
        self.server = server
        self.view = view
        self.nodes = nodes
        self.frames: dict[str, Any] = {}
        self.slider: Any = None
        self.stage: Any = None
        self._frame = 0
        self._scratch = mujoco.MjData(view.ts.world.model)
        self._lock = threading.Lock()  # slider callbacks of several browsers may run at once

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    @property
    def frame(self) -> int:
        """The trajectory frame shown."""
        return self._frame

    def show_frame(self, k: int) -> None:
        """Moves every body frame to trajectory frame ``k`` (qpos -> ``mj_kinematics`` -> body poses)."""
        traj = self.view.trajectory
        with self._lock:
            poses = body_poses(self.view.ts.world.model, traj.qpos[k], self._scratch)
        with self.server.atomic():
            for b, name in enumerate(self.nodes.bodies):
                if name and b > 0:
                    self.frames[name].position = poses[b, :3]
                    self.frames[name].wxyz = poses[b, 3:]
        self._frame = k
        if self.stage is not None:
            self.stage.value = traj.stages[int(traj.stage[k])]

    def stop(self) -> None:
        """Stops the server."""
        self.server.stop()


def _add_nodes(server: viser.ViserServer, nodes: SceneNodes) -> dict[str, Any]:
    """Adds every node to the server's scene; returns the frame handles by name."""
    frames = {}
    for f in nodes.frames:
        frames[f.name] = server.scene.add_frame(
            f.name,
            show_axes=f.axes > 0,
            axes_length=f.axes,
            axes_radius=f.axes / 20,
            position=f.pose[:3],
            wxyz=f.pose[3:],
        )
        if f.label:
            server.scene.add_label(f"{f.name}/label", f.label)
    for mn in nodes.meshes:
        server.scene.add_mesh_simple(
            mn.name,
            mn.vertices,
            mn.faces,
            color=np.asarray(mn.rgba[:3], dtype=float),
            opacity=float(mn.rgba[3]) if mn.rgba[3] < 1 else None,
            flat_shading=mn.flat,
            side="double",
            position=mn.pose[:3],
            wxyz=mn.pose[3:],
        )
    for p in nodes.points:
        server.scene.add_point_cloud(p.name, p.points, p.rgb, point_size=p.size, point_shape="circle")
    return frames


def serve(view: TaskView, host: str = "127.0.0.1", port: int = 8080) -> Viewer:
    """Starts a viser server (in its own threads) showing ``view``, with a time slider when the trajectory has more
    than one frame; ``port`` 0 takes a free one (a port in use: viser takes the next free one)."""
    require_viser()
    import viser

    server = viser.ViserServer(host=host, port=port, label=f"reorientbot {view.ts.task}", verbose=False)
    position, lookat = _camera()
    server.initial_camera.position = position
    server.initial_camera.look_at = lookat
    server.initial_camera.fov = float(np.radians(view.ts.world.model.vis.global_.fovy))  # as MuJoCo's pictures
    nodes = scene_nodes(view)
    viewer = Viewer(server, view, nodes)
    viewer.frames = _add_nodes(server, nodes)
    traj = view.trajectory
    server.gui.add_markdown(
        f"**{view.ts.task}** ({view.ts.gripper.name}): {view.ts.target_class} to the {view.ts.task.face} face"
    )
    if len(traj.time) > 1:
        t0, t1 = float(traj.time[0]), float(traj.time[-1])
        viewer.stage = server.gui.add_text("stage", initial_value=traj.stages[int(traj.stage[0])], disabled=True)
        slider = server.gui.add_slider(
            "time (s)", min=t0, max=t1, step=max((t1 - t0) / (len(traj.time) - 1), 1e-3), initial_value=t0
        )
        slider.on_update(lambda _: viewer.show_frame(frame_at(traj, float(slider.value))))
        viewer.slider = slider
    return viewer


__all__ = [
    "FrameNode",
    "MeshNode",
    "PointsNode",
    "SceneNodes",
    "TaskView",
    "Viewer",
    "body_poses",
    "drawn_geoms",
    "frame_at",
    "geom_mesh",
    "initial_trajectory",
    "load_selection",
    "load_trajectory",
    "load_view",
    "require_viser",
    "result_files",
    "scene_nodes",
    "serve",
    "world_nodes",
]
