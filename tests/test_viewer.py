"""rb view: the scene conversion (no browser), the run files it reads, its errors, and one page in headless Chromium."""

import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from rb import cli, selection, video, viewer
from rbcore import geometry
from rbcore.errors import ConfigError
from sim import render, robot

# The arm's configuration at the last frame of the fixture trajectory: away from the start, every joint turned.
Q_END = np.array([0.8, 0.3, -0.4, -1.6, 0.5, 2.2, 0.3])


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def write_trajectory(path: Path, ts, n: int = 6, shift: float = 0.0, columns: int = 0) -> Path:
    """A ``trajectory.npz`` in the format ``rb run`` writes (:class:`rb.video.Trajectory`), written here array by
    array: the initial state, the arm moving to Q_END over ``n`` frames at 0.1 s (stage "pick", then "reorient");
    ``shift`` moves the objects (m, along x), ``columns`` cuts qpos columns off."""
    start = viewer.initial_trajectory(ts).qpos[0]
    qpos = np.repeat(start[None], n, axis=0)
    adr = robot.joint_qpos_adr(ts.world.model)
    qpos[:, adr] = np.linspace(start[adr], Q_END, n)
    qpos[:, ts.world.object_qpos_adr] += shift
    np.savez(
        path,
        time=np.arange(n) * 0.1,
        qpos=qpos[:, : qpos.shape[1] - columns],
        stage=(np.arange(n) >= n // 2).astype(int),
        stages=np.array(["pick", "reorient"]),
    )
    return path


def write_selection(path: Path, ts, task: str | None = None) -> selection.SelectionRecord:
    """A ``selection.npz`` of a made-up selection for ``ts``: 3 x 2 positions x 4 orientations, 3 poses tried."""
    rng = np.random.default_rng(0)
    xy = np.array([[0.5 + 0.05 * i, -0.3 + 0.05 * j] for i in range(3) for j in range(2)])
    poses = np.column_stack([np.repeat(xy, 4, axis=0), np.full(24, 0.05), geometry.random_quat(rng, 24)])
    sel = selection.Selection(
        poses=poses[[3, 9, 17]],
        pick_order=np.zeros((3, 2), dtype=int),
        goal_order=np.zeros((3, 2), dtype=int),
        pickable=np.array([0.9, 0.8, 0.7]),
        validity=np.array([0.6, 0.5, 0.4]),
        length=np.array([2.0, 2.5, 3.0]),
        all_poses=poses,
        all_pickable=rng.uniform(size=24),
        scoring_time=0.1,
    )
    record = selection.SelectionRecord.of(sel, task or str(ts.task), ts.gripper.name, 2, poses[9])
    record.save(path)
    return record


@pytest.fixture(scope="module")
def view(task_scene):
    return viewer.load_view(task_scene)


@pytest.fixture()
def run_dir(task_scene, tmp_path):
    """An ``rb run --out`` folder of the task with both files."""
    write_trajectory(tmp_path / video.TRAJECTORY_FILE, task_scene)
    write_selection(tmp_path / selection.DATA_FILE, task_scene)
    return tmp_path


def _world_pose(nodes: viewer.SceneNodes, mesh: viewer.MeshNode) -> np.ndarray:
    parent = {f.name: f.pose for f in nodes.frames}[mesh.name.rsplit("/", 1)[0]]
    return geometry.pose_mul(parent, mesh.pose)


def test_every_drawn_geom_is_a_node_at_its_pose(view):
    m = view.ts.world.model
    d = mujoco.MjData(m)
    d.qpos[:] = view.trajectory.qpos[0]
    mujoco.mj_kinematics(m, d)
    nodes = viewer.scene_nodes(view)
    world = [mn for mn in nodes.meshes if mn.name.startswith("/world/")]
    drawn = viewer.drawn_geoms(m)
    assert sorted(mn.geom for mn in world) == sorted(drawn.tolist())
    for mn in world:
        T = _world_pose(nodes, mn)
        np.testing.assert_allclose(T[:3], d.geom_xpos[mn.geom], atol=1e-9)
        np.testing.assert_allclose(geometry.quat_to_mat(T[3:]), d.geom_xmat[mn.geom].reshape(3, 3), atol=1e-9)
        if m.geom_matid[mn.geom] < 0:
            np.testing.assert_allclose(mn.rgba, m.geom_rgba[mn.geom])
    # every body with a geom is drawn (the robot's links by their collision geoms); no object's collision hulls are
    bodies = {int(m.geom_bodyid[g]) for g in drawn}
    assert bodies == set(m.geom_bodyid[m.geom_rgba[:, 3] > 0].tolist())
    assert {m.body(f"panda/link{i}").id for i in range(8)} | {m.body("gripper/base").id} <= bodies
    hulls = np.concatenate(view.ts.world.object_geoms)
    assert not set(hulls.tolist()) & set(drawn.tolist())
    assert all(m.geom_group[g] == 2 for g in drawn if m.geom_bodyid[g] in view.ts.world.object_bodies)
    mesh_nodes = [mn for mn in world if m.geom_type[mn.geom] == mujoco.mjtGeom.mjGEOM_MESH]
    assert mesh_nodes and all(len(mn.vertices) == m.mesh_vertnum[m.geom_dataid[mn.geom]] for mn in mesh_nodes)


def test_primitive_meshes_have_their_geoms_sizes():
    m = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody>
        <geom type="box" size="0.1 0.2 0.3"/><geom type="sphere" size="0.05"/>
        <geom type="capsule" size="0.04 0.1"/><geom type="cylinder" size="0.03 0.2"/>
        <geom type="ellipsoid" size="0.1 0.05 0.02"/><geom type="plane" size="0.5 0.4 0.1"/>
        </worldbody></mujoco>"""
    )
    expected = [(0.1, 0.2, 0.3), (0.05, 0.05, 0.05), (0.04, 0.04, 0.14), (0.03, 0.03, 0.2), (0.1, 0.05, 0.02)]
    expected.append((0.5, 0.4, 0.0))
    for g, half in enumerate(expected):
        v, f = viewer.geom_mesh(m, g)
        assert v.dtype == np.float32 and f.dtype == np.uint32 and f.shape[1] == 3 and f.max() < len(v)
        np.testing.assert_allclose(v.max(axis=0), half, atol=1e-6)
        np.testing.assert_allclose(v.min(axis=0), -np.asarray(half), atol=1e-6)


def test_the_goal_is_a_translucent_copy_of_the_target_at_the_goal(view):
    ts = view.ts
    nodes = viewer.scene_nodes(view)
    goal = {f.name: f for f in nodes.frames}["/goal"]
    np.testing.assert_allclose(goal.pose, ts.goal.goal_pose)
    copies = [mn for mn in nodes.meshes if mn.name.startswith("/goal/")]
    m = ts.world.model
    target = [g for g in viewer.drawn_geoms(m) if m.geom_bodyid[g] == ts.world.object_bodies[ts.target]]
    assert [mn.geom for mn in copies] == target
    assert all(np.array_equal(mn.rgba, viewer.GOAL_RGBA) and mn.rgba[3] < 1 for mn in copies)


def test_the_time_slider_moves_the_robot_and_not_the_pile(task_scene, run_dir):
    view = viewer.load_view(task_scene, viewer.result_files(run_dir))
    traj, m = view.trajectory, task_scene.world.model
    first, last = viewer.body_poses(m, traj.qpos[0]), viewer.body_poses(m, traj.qpos[-1])
    link7 = m.body("panda/link7").id
    assert np.linalg.norm(last[link7, :3] - first[link7, :3]) > 0.05
    np.testing.assert_allclose(last[task_scene.world.object_bodies], first[task_scene.world.object_bodies])
    assert [viewer.frame_at(traj, t) for t in (-1.0, 0.0, 0.25, 99.0)] == [0, 0, 2, len(traj.time) - 1]
    pytest.importorskip("viser", reason=f"viser is not installed ({viewer.INSTALL_VIEWER})")
    served = viewer.serve(view, port=0)
    try:
        handle = served.frames["/world/panda.link7"]
        np.testing.assert_allclose(handle.position, first[link7, :3])
        served.slider.value = float(traj.time[-1])  # as a browser's drag does: the slider's callback runs
        assert served.frame == len(traj.time) - 1
        np.testing.assert_allclose(handle.position, last[link7, :3], atol=1e-9)
        np.testing.assert_allclose(np.abs(handle.wxyz @ last[link7, 3:]), 1.0, atol=1e-9)
        assert served.stage.value == "reorient"
    finally:
        served.stop()


def test_the_selection_is_written_and_drawn_coloured_by_score(task_scene, tmp_path):
    written = write_selection(tmp_path / "selection.npz", task_scene)
    record = selection.SelectionRecord.load(tmp_path / "selection.npz")
    assert record.task == str(task_scene.task) and record.gripper == task_scene.gripper.name and record.tried == 2
    for name in ("candidate_poses", "candidate_scores", "poses", "validity", "pickable", "length", "chosen"):
        np.testing.assert_array_equal(getattr(record, name), getattr(written, name))
    frames, meshes, dots = viewer.selection_nodes(task_scene, record)
    cells, best = selection.position_scores(record.candidate_poses, record.candidate_scores)
    assert len(dots.points) == len(cells) == 6
    np.testing.assert_allclose(dots.points[:, :2], cells)
    np.testing.assert_array_equal(dots.rgb, render.colormap(best, vmin=0.0, vmax=1.0))
    by_name = {f.name: f for f in frames}
    assert [by_name[f"/selection/tried/{k}"].label for k in (1, 2, 3)] == ["1", "2", "3"]
    np.testing.assert_allclose(by_name["/selection/chosen"].pose, record.poses[record.tried - 1])
    assert meshes and all(mn.name.startswith("/selection/chosen/") for mn in meshes)


def test_bad_result_folders_are_refused_with_one_line(task_scene, tmp_path):
    def refused(match: str, files=None) -> None:
        with pytest.raises(ConfigError, match=match) as e:
            viewer.load_view(task_scene, files if files is not None else viewer.result_files(tmp_path))
        assert "\n" not in str(e.value)

    with pytest.raises(ConfigError, match="no such folder"):
        viewer.result_files(tmp_path / "missing")
    with pytest.raises(ConfigError, match=r"holds neither trajectory\.npz nor selection\.npz"):
        viewer.result_files(tmp_path)
    traj = tmp_path / video.TRAJECTORY_FILE
    write_trajectory(traj, task_scene, columns=7)
    refused(rf"qpos has {task_scene.world.model.nq - 7} columns, .* has nq = {task_scene.world.model.nq}")
    write_trajectory(traj, task_scene, shift=0.3)
    refused("does not start from the pile of task")
    write_trajectory(traj, task_scene)
    video.Trajectory.load(traj)._replace(task=str(task_scene.task), gripper="l_shape").save(traj)  # same nq
    refused(rf"was written for task {task_scene.task} with the l_shape gripper, not {task_scene.task} with the i_shape")
    np.savez(traj, time=np.zeros(2), qpos=np.zeros((2, 3)))
    refused("is not a trajectory file: stage is not a file in the archive")
    traj.write_bytes(b"not a zip")
    refused("cannot be read as a trajectory file")
    traj.unlink()
    write_selection(tmp_path / selection.DATA_FILE, task_scene, task="999:left:0")
    refused(rf"written for task 999:left:0 with the i_shape gripper, not {task_scene.task}")


def test_rb_view_errors_come_before_any_scene_is_built(tmp_path, capsys, monkeypatch):
    def no_scene(*_):
        raise AssertionError("a scene was built")

    monkeypatch.setattr(cli, "_task_scene", no_scene)

    def error(*argv: str) -> str:
        assert cli.main(["view", *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("rb: error: ")
        return err

    assert "bad task '7-front'" in error("--task", "7-front")
    assert "unknown goal face 'top'" in error("--task", "7:top")
    assert "no such folder" in error("--task", "7:front", "--result", str(tmp_path / "missing"))
    assert "holds neither" in error("--task", "7:front", "--result", str(tmp_path))
    monkeypatch.setitem(sys.modules, "viser", None)  # as if not installed
    assert 'needs the viser package, which is not installed: pip install -e ".[viewer]"' in error("--task", "7:front")


@pytest.mark.skipif(_chromium() is None, reason="headless Chromium is not installed (apt-get install -y chromium)")
def test_the_page_shows_the_scene_in_headless_chromium(task_scene, run_dir, tmp_path):
    pytest.importorskip("viser", reason=f"viser is not installed ({viewer.INSTALL_VIEWER})")
    from PIL import Image

    served = viewer.serve(viewer.load_view(task_scene, viewer.result_files(run_dir)), port=0)
    # Software WebGL spends most of its time on shadow maps and the environment map's lighting: left out here.
    served.server.scene.configure_default_lights(cast_shadow=False)
    served.server.scene.configure_environment_map(None)
    shot = tmp_path / "page.png"
    width, height = 800, 600
    try:
        subprocess.run(
            [
                str(_chromium()),
                "--headless",
                "--no-sandbox",  # CI runs as root
                "--use-angle=swiftshader",  # WebGL on the CPU
                "--enable-unsafe-swiftshader",
                "--disable-dev-shm-usage",
                "--hide-scrollbars",
                "--no-first-run",
                f"--user-data-dir={tmp_path / 'profile'}",
                f"--window-size={width},{height}",
                "--virtual-time-budget=5000",
                f"--screenshot={shot}",
                served.url,
            ],
            check=True,
            capture_output=True,
            timeout=120,
        )
    finally:
        served.stop()
    image = np.asarray(Image.open(shot).convert("RGB"), dtype=int)
    assert image.shape == (height, width, 3)
    # The 3-D view left of the control panel, below the page's notices and above the axes gizmo: the background is
    # white, the table, robot and pile cover much of it.
    view = image[int(0.3 * height) : int(0.85 * height), : int(0.6 * width)]
    drawn = np.mean(np.abs(view - 255).max(axis=-1) > 30)
    assert drawn > 0.15, f"only {100 * drawn:.1f} % of the view is drawn (screenshot: {shot})"
