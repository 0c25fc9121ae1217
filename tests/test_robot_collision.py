"""The Panda's collision models (sim.collision_models, sim.panda_collision): the hull assets, their frames against the
capsules and the URDF they come from, the option through robot, planning scene and pipeline."""

import hashlib
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from plan.collision import CollisionChecker
from plan.planning_scene import PlanningScene
from plan.self_collision_pairs import self_collision, self_collision_path
from rb import pipeline
from rbcore.errors import AssetError, ConfigError
from rbcore.paths import panda_dir
from sim import collision_models, grippers, panda_collision, robot, scene
from sim.collision_models import COLLISION_MODELS

CAPSULES, MESHES = COLLISION_MODELS["capsules"], COLLISION_MODELS["meshes"]
# Capsules 1.8 cm (link7) into the table; the hulls 1.3 cm clear of it.
Q_LOW_WRIST = np.array([0.3, -1.11, -2.37, -2.86, 0.79, 2.35, 1.66])


@pytest.fixture(scope="module", params=sorted(grippers.GRIPPERS))
def models(request):
    g = grippers.gripper(request.param)
    return g, robot.robot_spec(g, CAPSULES).compile(), robot.robot_spec(g, MESHES).compile()


def test_the_meshes_model_keeps_masses_inertias_and_kinematics(models):
    _, cap, mesh = models
    assert cap.nbody == mesh.nbody and cap.njnt == mesh.njnt
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat"):
        np.testing.assert_allclose(getattr(mesh, field), getattr(cap, field), atol=1e-12, err_msg=field)
    names = [mesh.geom(i).name for i in range(mesh.ngeom)]
    for link in panda_collision.LINKS:
        gid = names.index(f"panda/{panda_collision.hull_geom(link)}")
        assert mesh.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH
        assert (mesh.geom_contype[gid], mesh.geom_conaffinity[gid]) == robot.ROBOT_BITS
        assert mesh.body(mesh.geom_bodyid[gid]).name == f"panda/{link}"
    capsules = [i for i, n in enumerate(names) if n.startswith("panda/") and "_c" in n]
    assert capsules and all(mesh.geom_contype[i] == mesh.geom_conaffinity[i] == 0 for i in capsules)
    assert all(mesh.geom_group[i] == panda_collision.INERTIA_GROUP for i in capsules)


def _hull_points_world(m: mujoco.MjModel, d: mujoco.MjData) -> dict[str, np.ndarray]:
    """Every hull's vertices in the world, from the compiled model (MuJoCo recentres meshes into the geom frame)."""
    out = {}
    for link in panda_collision.LINKS:
        g = m.geom(f"panda/{panda_collision.hull_geom(link)}")
        mid = m.geom_dataid[g.id]
        v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        out[link] = v @ d.geom_xmat[g.id].reshape(3, 3).T + d.geom_xpos[g.id]
    return out


def _outside_capsules(m: mujoco.MjModel, d: mujoco.MjData, p: np.ndarray) -> np.ndarray:
    """How far (m) each point lies outside the union of the robot's collision capsules."""
    best = np.full(len(p), np.inf)
    for i in range(m.ngeom):
        if m.geom_type[i] != mujoco.mjtGeom.mjGEOM_CAPSULE or not m.geom(i).name.startswith("panda/"):
            continue
        axis = d.geom_xmat[i].reshape(3, 3)[:, 2] * m.geom_size[i, 1]
        a, ab = d.geom_xpos[i] - axis, 2 * axis
        t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - m.geom_size[i, 0])
    return best


def test_the_hulls_lie_within_the_capsules(models):
    """The frames line up (a hull in the wrong frame would leave the capsules by decimetres) and the capsules are
    the conservative model: every hull vertex lies inside the capsules, up to 1 cm at the base's back."""
    _, cap, mesh = models
    dc, dm = mujoco.MjData(cap), mujoco.MjData(mesh)
    rng = np.random.default_rng(0)
    for q in [robot.HOME_Q, *rng.uniform(robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1], (8, 7))]:
        for m, d in ((cap, dc), (mesh, dm)):
            d.qpos[robot.joint_qpos_adr(m)] = q
            mujoco.mj_kinematics(m, d)
        for link, pts in _hull_points_world(mesh, dm).items():
            worst = float(_outside_capsules(cap, dc, pts).max())
            assert worst < (0.012 if link == "link0" else 0.002), (link, worst)


def test_the_urdf_link_frames_are_the_bodies_of_panda_xml():
    """The build records the URDF's joint origins (xyz, fixed-axis rpy); they are panda.xml's modified-DH bodies."""
    origins = panda_collision.load_meta()["urdf_joint_origins"]
    assert sorted(origins) == [f"link{i}" for i in range(1, 9)]
    m = mujoco.MjModel.from_xml_path(str(panda_dir() / "panda.xml"))
    for link, o in origins.items():
        body = m.body("flange" if link == "link8" else link)
        r, p, y = o["rpy"]
        quat, tmp = np.zeros(4), np.zeros(4)
        qx, qy, qz = (np.r_[np.cos(a / 2), np.sin(a / 2) * e] for a, e in zip((r, p, y), np.eye(3), strict=True))
        mujoco.mju_mulQuat(tmp, qz, qy)
        mujoco.mju_mulQuat(quat, tmp, qx)  # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
        np.testing.assert_allclose(m.body_pos[body.id], o["xyz"], atol=1e-9, err_msg=link)
        assert abs(abs(float(quat @ m.body_quat[body.id])) - 1.0) < 1e-9, link


def test_the_asset_files_match_their_recorded_checksums():
    folder = panda_collision.collision_dir()
    meta = panda_collision.load_meta()
    assert meta["source"]["licence"] == "Apache-2.0" and meta["source"]["package"] == "pybullet"
    assert set(meta["sha256"]) == {panda_collision.hull_file(link) for link in panda_collision.LINKS}
    for name, sha in meta["sha256"].items():
        data = (folder / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == sha, f"{name} changed; rerun `rb assets panda-collision`"
        assert len(data) < 100_000
        assert int.from_bytes(data[80:84], "little") <= meta["max_faces"]  # binary STL: the face count
    licence = (folder / panda_collision.LICENCE_FILE).read_bytes()
    assert hashlib.sha256(licence).hexdigest() == meta["source"]["sha256"]["LICENSE.txt"]
    assert b"Apache License" in licence
    assert all(0.9 < s["fill_ratio"] <= 1.0 for s in meta["links"].values())  # one hull per link is a fair fit


def test_an_unknown_model_is_refused_with_the_known_ones():
    with pytest.raises(AssetError, match="unknown robot collision model 'spheres'; known: capsules, meshes"):
        collision_models.collision_model("spheres")
    assert collision_models.as_collision_model("meshes") is MESHES
    assert collision_models.as_collision_model(MESHES) is MESHES
    c = pipeline.default_config()
    assert c.robot_collision == collision_models.DEFAULT_COLLISION_MODEL == "capsules"
    c.robot_collision = "spheres"
    with pytest.raises(ConfigError, match="unknown robot collision model 'spheres'"):
        pipeline.validate_config(c)


def test_run_task_refuses_a_scene_of_another_model():
    c = pipeline.default_config()
    c.robot_collision = "meshes"
    ts = SimpleNamespace(collision=CAPSULES)  # refused before anything else of the scene is read
    with pytest.raises(ConfigError, match="collides as 'capsules'"):
        pipeline.run_task(ts, method=None, config=c)  # type: ignore[arg-type]


def test_a_planning_scene_with_meshes_checks_free_and_colliding_configurations():
    mesh = CollisionChecker(PlanningScene(shelf=False, collision=MESHES))
    cap = CollisionChecker(PlanningScene(shelf=False, collision=CAPSULES))
    assert mesh.check(robot.HOME_Q).valid and cap.check(robot.HOME_Q).valid
    low = cap.check(Q_LOW_WRIST)
    assert not low.valid and ("panda/link7_c0", "table") in low.pairs
    free = mesh.check(Q_LOW_WRIST)
    assert free.valid and free.pairs == ()
    assert not mesh.check(Q_LOW_WRIST, margin=0.02).valid  # ... by 1.3 cm: the table is there
    names = {mesh.model.geom(i).name for i in range(mesh.model.ngeom)}
    assert {f"panda/{panda_collision.hull_geom(link)}" for link in panda_collision.LINKS} <= names
    # Self-collision goes through the meshes model's own pairs: the wrist folded onto link 5.
    folded = np.array([2.711, -1.711, 2.107, -0.126, 2.649, 0.543, 2.739])
    assert mesh.check(folded).pairs == (("panda/link5_hull", "panda/link7_hull"),)


@pytest.mark.parametrize("gripper", sorted(grippers.GRIPPERS))
def test_the_meshes_self_collision_pairs_are_of_its_geoms(gripper):
    g = grippers.gripper(gripper)
    path = self_collision_path(g, MESHES)
    assert path.name == f"self_collision_{gripper}_meshes.json" and path.is_file()
    sc = self_collision(g, MESHES)
    assert sc.collision == "meshes" and len(sc.kept) > 10
    assert ("panda/link6_hull", "panda/link7_hull") in sc.adjacent
    m = robot.robot_spec(g, MESHES).compile()
    colliding = {m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i]}
    assert {n for pair in sc.kept + sc.adjacent + sc.never for n in pair} <= colliding
    assert self_collision(g, CAPSULES).collision == "capsules"


def test_the_execution_world_takes_the_model():
    g = grippers.gripper("i_shape")
    m = scene.new_world_spec(gripper=g, collision=MESHES).compile()
    gid = m.geom("panda/link7_hull").id
    assert (m.geom_contype[gid], m.geom_conaffinity[gid]) == robot.ROBOT_BITS
    with pytest.raises(KeyError):
        scene.new_world_spec(gripper=g).compile().geom("panda/link7_hull")


def test_a_rebuild_writes_the_shipped_bytes(tmp_path):
    """``rb assets panda-collision`` is deterministic: from the same pybullet, the shipped files byte for byte."""
    pytest.importorskip("pybullet_data")
    import importlib.metadata

    shipped = panda_collision.collision_dir()
    if importlib.metadata.version("pybullet") != panda_collision.load_meta()["source"]["version"]:
        pytest.skip("another pybullet than the one the hulls were built from")
    panda_collision.build(tmp_path, log=lambda line: None)
    for path in sorted(shipped.iterdir()):
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in shipped.iterdir())
