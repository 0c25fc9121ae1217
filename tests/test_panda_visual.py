"""The Panda's visual meshes (sim.panda_visual): the assets and their checksums, where they sit against the capsules,
that they change neither dynamics nor collision nor ray casts, the pictures they make, and ``rb assets panda-visual``.
"""

import hashlib
import importlib.util
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from rb import cli, pipeline
from rbcore.errors import AssetError, RenderError
from sim import grippers, panda_collision, panda_visual, raycast, render, robot, scene
from sim.collision_models import COLLISION_MODELS

GRIPPER = grippers.gripper("i_shape")
# How far (m) each link's visual vertices leave the union of that link's own capsules, as measured (over the home
# configuration and 300 random ones: the same everywhere, both are fixed in the link's body). The mesh of link i
# holds the housing of joint i + 1 at its far end (35-71 % of its vertices lie nearest to it); panda.xml covers that
# housing with the capsule of body i + 1, which lies along joint i + 1's axis, so that the joint turns it in place.
# So a link's own capsules leave its visual mesh out by 5.4-11.2 cm; the union of all the arm's capsules covers it
# (ALL_CAPSULES_BOUND).
OWN_CAPSULES_BOUND = {
    "link0": 0.0541,
    "link1": 0.0556,
    "link2": 0.1116,
    "link3": 0.0898,
    "link4": 0.0952,
    "link5": 0.0706,
    "link6": 0.0620,
    "link7": -0.0059,
}
# ... and the union of all the arm's capsules: every link's mesh 5.9 mm or more inside, except the base's back,
# 10.5 mm out (the hulls' test_robot_collision finds the same 1 cm: link0's visual mesh is its collision mesh).
ALL_CAPSULES_BOUND = {"link0": 0.0105, **dict.fromkeys(panda_collision.LINKS[1:], -0.0059)}
MARGIN = 0.002


def _compiled(collision: str = "capsules", without_in: Path | None = None, bin_at=None) -> mujoco.MjModel:
    """A world with the robot and its visual meshes, or without them: their folder is ``without_in``/absent;
    ``bin_at``: a narrow bin's walls around that (x, y), cutting through the arm at home."""
    with pytest.MonkeyPatch.context() as mp:
        if without_in is not None:
            mp.setattr(panda_visual, "visual_dir", lambda: without_in / "absent")
        spec = scene.new_world_spec(gripper=GRIPPER, collision=COLLISION_MODELS[collision])
    if bin_at is not None:
        scene.add_bin(spec, bin_at, 0.06, 2.0, 0.7)
    return spec.compile()


@pytest.fixture(scope="module")
def with_visuals() -> mujoco.MjModel:
    return scene.new_world_spec(gripper=GRIPPER).compile()


def _names(m: mujoco.MjModel) -> list[str]:
    return [m.geom(i).name for i in range(m.ngeom)]


def _visual_geoms(m: mujoco.MjModel) -> list[int]:
    return [i for i, n in enumerate(_names(m)) if "_visual_" in n and n.startswith("panda/")]


def test_the_asset_files_match_their_recorded_checksums():
    folder = panda_visual.visual_dir()
    meta = panda_visual.load_meta()
    src = meta["source"]
    assert src["licence"] == "Apache-2.0" and src["package"] == "pybullet"
    # The same URDF as the hulls': its link frames are panda.xml's bodies (test_robot_collision checks them).
    assert src["sha256"]["panda.urdf"] == panda_collision.load_meta()["source"]["sha256"]["panda.urdf"]
    assert all(o == {"xyz": [0.0] * 3, "rpy": [0.0] * 3} for o in meta["urdf_visual_origins"].values())
    assert {p["link"] for p in meta["parts"]} == set(panda_collision.LINKS)
    total = 0
    for p in meta["parts"]:
        data = (folder / p["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == p["sha256"], f"{p['file']} changed; rerun `rb assets panda-visual`"
        assert int.from_bytes(data[80:84], "little") == p["faces"] <= meta["max_faces"]  # binary STL: the face count
        assert p["faces"] <= p["source_faces"] and p["deviation_m"] < 0.002
        total += len(data)
    files = {p["file"] for p in meta["parts"]} | {"visual.json", "README.md", "LICENSE.txt"}
    assert {path.name for path in folder.iterdir()} == files
    assert total + sum((folder / n).stat().st_size for n in ("visual.json", "README.md", "LICENSE.txt")) < 3_000_000
    assert b"Apache License" in (folder / "LICENSE.txt").read_bytes()
    colours = {tuple(p["rgba"]) for p in meta["parts"]}
    assert (1.0, 1.0, 1.0, 1.0) in colours and any(max(c[:3]) < 0.2 for c in colours)  # white and near-black parts


def _capsule_outside(m: mujoco.MjModel, d: mujoco.MjData, capsules: list[int], p: np.ndarray) -> np.ndarray:
    """How far (m) each point lies outside the union of the given capsule geoms."""
    best = np.full(len(p), np.inf)
    for i in capsules:
        axis = d.geom_xmat[i].reshape(3, 3)[:, 2] * m.geom_size[i, 1]
        a, ab = d.geom_xpos[i] - axis, 2 * axis
        t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - m.geom_size[i, 0])
    return best


def _world_vertices(m: mujoco.MjModel, d: mujoco.MjData, geom: int) -> np.ndarray:
    """A mesh geom's vertices in the world (MuJoCo recentres meshes into the geom frame)."""
    mid = m.geom_dataid[geom]
    v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    return v @ d.geom_xmat[geom].reshape(3, 3).T + d.geom_xpos[geom]


def test_the_visual_meshes_sit_where_the_capsules_are(with_visuals):
    """Per link, how far the visual vertices leave that link's capsules and all the arm's capsules: the measured
    bounds (a part in a wrong frame would move them by decimetres)."""
    m = with_visuals
    d = mujoco.MjData(m)
    names = _names(m)
    capsules = [
        i for i, n in enumerate(names) if n.startswith("panda/") and m.geom_type[i] == mujoco.mjtGeom.mjGEOM_CAPSULE
    ]
    rng = np.random.default_rng(0)
    own: dict[str, float] = {}
    union: dict[str, float] = {}
    for q in [robot.HOME_Q, *rng.uniform(robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1], (4, 7))]:
        d.qpos[robot.joint_qpos_adr(m)] = q
        mujoco.mj_kinematics(m, d)
        for link in panda_collision.LINKS:
            pts = np.concatenate(
                [_world_vertices(m, d, i) for i in _visual_geoms(m) if names[i].startswith(f"panda/{link}_")]
            )
            mine = [i for i in capsules if names[i].startswith(f"panda/{link}_c")]
            own[link] = max(own.get(link, -np.inf), float(_capsule_outside(m, d, mine, pts).max()))
            union[link] = max(union.get(link, -np.inf), float(_capsule_outside(m, d, capsules, pts).max()))
    for link in panda_collision.LINKS:
        assert abs(own[link] - OWN_CAPSULES_BOUND[link]) < MARGIN, (link, own[link])
        assert union[link] < ALL_CAPSULES_BOUND[link] + MARGIN, (link, union[link])


@pytest.mark.parametrize("collision", sorted(COLLISION_MODELS))
def test_the_parts_are_visual_only_and_change_no_dynamics_or_collision(collision, tmp_path):
    elbow = robot.dh_transforms(robot.HOME_Q)[3][:2, 3]
    m = _compiled(collision, bin_at=elbow)
    bare = _compiled(collision, without_in=tmp_path, bin_at=elbow)
    visual = _visual_geoms(m)
    assert len(visual) == len(panda_visual.load_meta()["parts"]) and not _visual_geoms(bare)
    assert all(
        m.geom_type[i] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[i] == panda_visual.VISUAL_GROUP for i in visual
    )
    assert all(m.geom_contype[i] == m.geom_conaffinity[i] == 0 for i in visual)
    dm, db = mujoco.MjData(m), mujoco.MjData(bare)
    mujoco.mj_setConst(m, dm)
    mujoco.mj_setConst(bare, db)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_subtreemass", "dof_invweight0"):
        np.testing.assert_array_equal(getattr(m, field), getattr(bare, field), err_msg=field)

    assert _colliding(m) == _colliding(bare)
    links = [
        i
        for i, n in enumerate(_names(m))
        if n.startswith("panda/link") and (m.geom_contype[i] or m.geom_conaffinity[i])
    ]
    assert links and all(m.geom_group[i] == panda_visual.LINK_COLLISION_GROUP for i in links)
    assert all(bare.geom(m.geom(i).name).group == 3 for i in links)  # without the meshes, pictures show these
    # The bin's walls through the elbow: the same contacts and the same motion, step for step.
    for model, data in ((m, dm), (bare, db)):
        data.qpos[robot.joint_qpos_adr(model)] = robot.HOME_Q
        data.ctrl[robot.actuator_ids(model)[0]] = robot.HOME_Q + 0.1
        for _ in range(50):
            mujoco.mj_step(model, data)
    assert _contacts(m, dm) == _contacts(bare, db) != []
    np.testing.assert_array_equal(dm.qpos, db.qpos)
    np.testing.assert_array_equal(dm.qvel, db.qvel)


def _colliding(m: mujoco.MjModel) -> list[tuple]:
    """Every colliding geom: name, body, type, size, pose in the body, collision bits, friction, margin."""
    out = []
    for i in range(m.ngeom):
        if m.geom_contype[i] or m.geom_conaffinity[i]:
            row = (m.geom(i).name, m.body(m.geom_bodyid[i]).name, int(m.geom_type[i]), *m.geom_size[i], *m.geom_pos[i])
            out.append((*row, *m.geom_quat[i], int(m.geom_contype[i]), int(m.geom_conaffinity[i]), *m.geom_friction[i]))
            out[-1] += (float(m.geom_margin[i]),)
    return out


def _contacts(m: mujoco.MjModel, d: mujoco.MjData) -> list[tuple[str, str, float]]:
    return [(m.geom(c.geom1).name, m.geom(c.geom2).name, float(c.dist)) for c in d.contact[: d.ncon]]


def test_the_ray_casts_do_not_see_the_visual_meshes(with_visuals):
    """The heightmap and the depth camera see groups 0 and 2: with the arm above the pile, not the arm."""
    m = with_visuals
    d = mujoco.MjData(m)
    d.qpos[robot.joint_qpos_adr(m)] = pipeline.start_configuration(GRIPPER)
    mujoco.mj_forward(m, d)
    assert panda_visual.VISUAL_GROUP not in np.flatnonzero(raycast.VISIBLE_GROUPS)
    np.testing.assert_array_equal(raycast.heightmap(m, d), 0.0)  # the bare table
    m.geom_group[_visual_geoms(m)] = 2
    try:
        assert raycast.heightmap(m, d).max() > 0.2  # the same arm, drawn in the visual group, would be seen
    finally:
        m.geom_group[_visual_geoms(m)] = panda_visual.VISUAL_GROUP


def _render_or_skip(m: mujoco.MjModel) -> np.ndarray:
    """The overview of a robot world with the arm at home."""
    d = mujoco.MjData(m)
    d.qpos[robot.joint_qpos_adr(m)] = robot.HOME_Q
    mujoco.mj_forward(m, d)
    try:
        return render.render_scene(m, d, "overview", width=480, height=360)
    except RenderError as e:
        pytest.skip(f"no OpenGL backend: {e}")


def test_the_overview_draws_the_real_panda_not_white_capsules(with_visuals, tmp_path):
    m = with_visuals
    bare = _compiled(without_in=tmp_path)
    image = _render_or_skip(m)
    capsules = _render_or_skip(bare)
    visual = _visual_geoms(m)
    saved = m.geom_rgba[visual].copy()
    m.geom_rgba[visual] = [1.0, 0.0, 1.0, 1.0]  # the arm's pixels: where it is drawn magenta
    try:
        marked = _render_or_skip(m).astype(int)
    finally:
        m.geom_rgba[visual] = saved
    arm = (marked[..., 0] > 2 * marked[..., 1] + 20) & (marked[..., 2] > 2 * marked[..., 1] + 20)
    assert arm.sum() > 2000
    lum = image[arm].astype(float).mean(axis=1)
    assert (lum > 170).mean() > 0.5 and (lum < 90).mean() > 0.05  # white, with its dark parts (capsules: 0.5 %)
    assert np.abs(image.astype(int) - capsules.astype(int)).mean() > 2.0


def test_a_missing_folder_leaves_the_capsules_and_a_broken_one_is_refused(monkeypatch, tmp_path):
    parts = panda_visual.load_meta()["parts"]
    monkeypatch.setattr(panda_visual, "visual_dir", lambda: tmp_path / "absent")
    spec = scene.new_world_spec(gripper=GRIPPER)  # built: the links drawn as their capsules (test above)
    assert not panda_visual.use_link_visuals(spec)
    broken = tmp_path / "broken"
    broken.mkdir()
    with pytest.raises(AssetError, match=r"visual meshes are broken .*visual.json.*run `rb assets panda-visual`"):
        panda_visual.use_link_visuals(spec, folder=broken)
    (broken / "visual.json").write_text(json.dumps({"parts": parts[:1]}))
    with pytest.raises(AssetError, match=r"link0_visual_0.stl is missing; run `rb assets panda-visual`"):
        panda_visual.use_link_visuals(spec, folder=broken)


def test_the_obj_reader_and_the_colours(tmp_path):
    (tmp_path / "a.obj").write_text(
        "mtllib a.mtl\no shell\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0.1 0.9\nvt 0.9 0.9\nvt 0.9 0.1\n"
        "usemtl white\nf 1/1 2/2 3/3\no cap\nusemtl dark\nf -4//1 -2//1 -1//1\nf 1 2 3 4\n"
    )
    (tmp_path / "a.mtl").write_text("newmtl white\nKd 1 1 1\nmap_Kd t.png\nnewmtl dark\nKd 0.25 0.25 0.25\nd 0.5\n")
    obj = panda_visual.read_obj(tmp_path / "a.obj")
    assert [g.name for g in obj.groups] == ["shell/white", "cap/dark"]
    np.testing.assert_array_equal(obj.groups[1].faces, [[0, 2, 3], [0, 1, 2], [0, 2, 3]])  # negative, then a fan
    assert (obj.groups[1].uvs == -1).all() and obj.mtllib == "a.mtl"
    materials = panda_visual.read_mtl(tmp_path / "a.mtl")
    texture = np.zeros((10, 10, 3))
    texture[:5] = [0.5, 0.6, 0.8]  # the top half (v > 0.5)
    white, dark = (panda_visual.group_rgba(g, obj.texcoords, materials[g.material], texture, ()) for g in obj.groups)
    assert white == (0.33, 0.4, 0.53, 1.0)  # two of its three UVs in the coloured half, Kd 1
    assert dark == (0.25, 0.25, 0.25, 0.5)  # no texture: Kd, alpha d
    assert panda_visual.group_rgba(obj.groups[0], obj.texcoords, None, texture, (1, 0.5, 0, 1)) == (1, 0.5, 0, 1)


def test_a_visual_origin_other_than_the_identity_is_refused():
    ok = panda_visual.UrdfVisual("meshes/visual/link1.obj", (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    panda_visual.check_identity_origins({"link1": ok})
    moved = panda_visual.UrdfVisual(ok.mesh, ok.rgba, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0))
    with pytest.raises(AssetError, match=r"visual of link1 has origin xyz=\[0.0, 0.0, 0.1\].*identity origins only"):
        panda_visual.check_identity_origins({"link1": moved})


def test_the_command_without_pybullet_is_a_one_line_error(monkeypatch, capsys):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "pybullet_data" else find_spec(name, *a)
    )
    before = {p.name: p.stat().st_mtime_ns for p in panda_visual.visual_dir().iterdir()}
    assert cli.main(["assets", "panda-visual"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "building the Panda's visual meshes needs the pybullet package" in err and "pip install -e" in err
    assert str(panda_visual.visual_dir()) in err
    assert {p.name: p.stat().st_mtime_ns for p in panda_visual.visual_dir().iterdir()} == before


@pytest.mark.slow
def test_a_rebuild_writes_the_shipped_bytes(tmp_path: Path):
    """``rb assets panda-visual`` is deterministic: from the same pybullet, the shipped files byte for byte."""
    pytest.importorskip("pybullet_data")
    import importlib.metadata

    shipped = panda_visual.visual_dir()
    if importlib.metadata.version("pybullet") != panda_visual.load_meta()["source"]["version"]:
        pytest.skip("another pybullet than the one the parts were built from")
    panda_visual.build(tmp_path, log=lambda line: None)
    for path in sorted(shipped.iterdir()):
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in shipped.iterdir())
