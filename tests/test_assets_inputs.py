"""The asset pipeline on inputs it must bound, warn about or refuse: dense meshes, implausible masses and
poses, shipped classes and class names; through sim.assets_build and `rb assets build`."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from rb import cli
from rbcore.errors import AssetError
from sim import assets_build, assets_checks, assets_mesh, assets_progress, objects
from sim.assets_build import register_mesh

REPO_OBJECTS = Path(__file__).resolve().parents[1] / "assets" / "objects"


def _silent(_: str) -> None:
    """Swallows build-log lines."""


def _export(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


@pytest.fixture
def box_stl(tmp_path: Path) -> Path:
    """A 0.1 x 0.05 x 0.03 m box (150 cm^3) as a binary STL."""
    return _export(trimesh.creation.box((0.1, 0.05, 0.03)), tmp_path / "src" / "box.stl")


# ----------------------------------------------------------------------------------- the face bound and progress


def test_a_dense_mesh_is_decimated_with_a_log_line(tmp_path: Path):
    src = _export(trimesh.creation.icosphere(subdivisions=4, radius=0.05), tmp_path / "ball.stl")  # 5120 faces
    said: list[str] = []
    report = register_mesh(src, "ball", 0.3, out_root=tmp_path / "a", max_faces=1000, log=said.append)
    assert report.input_faces == 5120 and 900 <= report.faces <= 1000
    line = f"decimate: 5120 -> {report.faces} faces (more than max_faces 1000"
    assert any(line in s for s in said) and any(s.startswith(line) for s in report.log)
    visual = trimesh.load(tmp_path / "a" / "ball" / "visual.stl", force="mesh")
    assert len(visual.faces) == report.faces
    assert report.volume == pytest.approx(4 / 3 * np.pi * 0.05**3, rel=0.02)
    # Decimation is deterministic: the same input gives the same bytes.
    register_mesh(src, "ball", 0.3, out_root=tmp_path / "b", max_faces=1000, log=_silent)
    for f in sorted(p.name for p in (tmp_path / "a" / "ball").iterdir()):
        assert (tmp_path / "a" / "ball" / f).read_bytes() == (tmp_path / "b" / "ball" / f).read_bytes(), f


def test_a_mesh_under_the_bound_is_built_as_it_is(tmp_path: Path, box_stl: Path):
    report = register_mesh(box_stl, "box", 0.2, out_root=tmp_path / "objects", max_faces=12, log=_silent)
    assert report.input_faces == report.faces == 12
    assert not any(line.startswith("decimate:") for line in report.log)


def test_decimation_without_its_backend_says_what_to_install(monkeypatch):
    import importlib.util

    mesh = trimesh.creation.icosphere(subdivisions=2)  # 320 faces
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "fast_simplification" else real(n, *a))
    with pytest.raises(AssetError, match=r"320 faces, more than max_faces 100; .*pip install fast-simplification"):
        assets_mesh.decimate(mesh, 100, _silent)
    assert assets_mesh.decimate(mesh, 320, _silent) is mesh


def test_the_face_bound_leaves_the_shipped_meshes_alone():
    for name in objects.YCB_CLASSES:
        mesh = assets_mesh.load_mesh(assets_build.ycb_mesh_path(name))
        assets_mesh.clean(mesh, _silent)
        assert len(mesh.faces) <= assets_build.MAX_FACES, name
        meta = json.loads((REPO_OBJECTS / name / "meta.json").read_text())
        assert not any(line.startswith(("decimate:", "warning:")) for line in meta["build_log"]), name


def test_every_step_is_logged_with_its_time_and_coacd_gets_an_estimate(tmp_path: Path, box_stl: Path):
    said: list[str] = []
    report = register_mesh(box_stl, "box", 0.2, out_root=tmp_path / "objects", log=said.append)
    steps = [s for s in said if s.startswith("[box] step ")]
    assert [s.split(":")[0] for s in steps] == [
        f"[box] step {k}/{assets_progress.N_STEPS} {step}"
        for k, step in enumerate(
            ["load", "clean", "repair", "decompose", "mass properties and files", "upright", "write"], start=1
        )
    ]
    assert all(s.endswith(" s in all)") for s in steps)
    estimate = next(i for i, s in enumerate(said) if s.startswith("[box] coacd:"))
    assert "12 faces" in said[estimate] and "estimate:" in said[estimate]
    assert said.index(steps[2]) < estimate < said.index(steps[3])  # after repair, before coacd has run
    # Wall times stay out of the build log, so that the same input still gives the same bytes.
    assert not any("step " in line or "estimate" in line for line in report.log)


def test_the_coacd_estimate_grows_with_faces_and_a_lower_threshold():
    low, high = assets_progress.coacd_seconds(16_384, 0.05)
    assert 0 < low < high
    assert assets_progress.coacd_seconds(1_310_720, 0.05)[1] > 10 * high
    assert assets_progress.coacd_seconds(16_384, 0.02)[0] > low
    assert assets_progress.coacd_seconds(2_048, 0.05)[1] == high  # a concave shape's time is mostly its shape's
    assert "estimate: 1 s to 10 min" in assets_progress.coacd_estimate(16_384, 0.05)


# ----------------------------------------------------------------------------------- warnings


@pytest.mark.parametrize(("mass", "warns"), [(0.2, False), (100.0, True), (1e-4, True)])
def test_an_implausible_density_is_a_warning_in_the_build_log(tmp_path: Path, box_stl: Path, mass, warns):
    report = register_mesh(box_stl, "box", mass, out_root=tmp_path / "objects", log=_silent)
    meta = json.loads((tmp_path / "objects" / "box" / "meta.json").read_text())
    density = [line for line in meta["build_log"] if line.startswith("warning: density")]
    assert report.warnings == tuple(density)
    assert bool(density) == warns
    if warns:
        assert f"{mass / 1.5e-4:.3g} kg/m^3" in density[0] and "10-20000 kg/m^3" in density[0]


def test_the_density_range_holds_every_shipped_class():
    for name in objects.YCB_CLASSES:
        meta = json.loads((REPO_OBJECTS / name / "meta.json").read_text())
        assert assets_checks.density_warning(meta["mass"], meta["volume"]) is None, name


def test_an_upright_pose_far_from_the_nominal_one_is_a_warning(tmp_path: Path):
    # A 20 cm rod stood on its end, leaning 10 deg: it falls over, about 80 deg from its nominal pose.
    rod = trimesh.creation.box((0.02, 0.02, 0.2))
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.radians(10), [1, 0, 0]))
    src = _export(rod, tmp_path / "rod.stl")
    report = register_mesh(src, "rod", 0.1, out_root=tmp_path / "objects", log=_silent)
    tilt = json.loads((tmp_path / "objects" / "rod" / "meta.json").read_text())["upright_tilt_deg"]
    assert tilt > assets_checks.MAX_UPRIGHT_TILT_DEG
    assert len(report.warnings) == 1 and f"settled {tilt:.1f} deg from its nominal upright pose" in report.warnings[0]
    assert assets_checks.upright_warning(assets_checks.MAX_UPRIGHT_TILT_DEG) is None


# ----------------------------------------------------------------------------------- shipped classes


def test_replacing_a_shipped_class_needs_replace_shipped(tmp_path: Path, box_stl: Path):
    root = tmp_path / "objects"
    register_mesh(box_stl, "003_cracker_box", 0.2, out_root=root, log=_silent)  # nothing to replace yet
    before = (root / "003_cracker_box" / "meta.json").read_bytes()
    with pytest.raises(AssetError, match=r"003_cracker_box is a shipped class .*replace_shipped=True"):
        register_mesh(box_stl, "003_cracker_box", 0.3, out_root=root, force=True, log=_silent)
    assert (root / "003_cracker_box" / "meta.json").read_bytes() == before
    register_mesh(box_stl, "003_cracker_box", 0.3, out_root=root, force=True, replace_shipped=True, log=_silent)
    assert objects.load("003_cracker_box", root).mass == 0.3
    register_mesh(box_stl, "box", 0.2, out_root=root, log=_silent)
    register_mesh(box_stl, "box", 0.3, out_root=root, force=True, log=_silent)  # a user class needs force alone


def test_build_ycb_refuses_before_building_anything(tmp_path: Path):
    (tmp_path / "036_wood_block").mkdir()
    said: list[str] = []
    with pytest.raises(AssetError, match=r"036_wood_block is a shipped class"):
        assets_build.build_ycb(["004_sugar_box", "036_wood_block"], tmp_path, force=True, log=said.append)
    assert said == [] and sorted(p.name for p in tmp_path.iterdir()) == ["036_wood_block"]


@pytest.mark.parametrize(
    "argv",
    [
        ["assets", "build", "--only", "004_sugar_box", "--force"],
        ["assets", "build", "--mesh", "{box}", "--name", "004_sugar_box", "--mass", "0.2", "--force"],
    ],
)
def test_cli_force_onto_a_shipped_class_is_a_one_line_error(tmp_path, box_stl, monkeypatch, capsys, argv):
    monkeypatch.setenv("RB_ASSETS", str(tmp_path / "assets"))
    (tmp_path / "assets" / "objects" / "004_sugar_box").mkdir(parents=True)
    assert cli.main([a.replace("{box}", str(box_stl)) for a in argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "004_sugar_box is a shipped class" in err
    assert "--replace-shipped" in err
    assert list((tmp_path / "assets" / "objects" / "004_sugar_box").iterdir()) == []


# ----------------------------------------------------------------------------------- names and options


def test_a_hyphenated_name_registers_and_compiles(tmp_path: Path, box_stl: Path):
    root = tmp_path / "objects"
    register_mesh(box_stl, "my-part", 0.2, out_root=root, log=_silent)
    obj = objects.load("my-part", root)
    world = mujoco.MjSpec()
    world.worldbody.add_frame(pos=[0, 0, 0.1]).attach_body(obj.load_spec().body("my-part"), "p0/", "")
    model = world.compile()
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "p0/my-part/hull_00") >= 0


@pytest.mark.parametrize("name", ["-part", "my.part", "my/part", "my part", "a" * 65])
def test_names_outside_the_rule_are_rejected(tmp_path: Path, box_stl: Path, name: str):
    with pytest.raises(AssetError, match=r"invalid object name .*hyphens"):
        register_mesh(box_stl, name, 0.2, out_root=tmp_path / "objects", log=_silent)


def test_cli_registers_a_hyphenated_name(tmp_path, box_stl, monkeypatch, capsys):
    monkeypatch.setenv("RB_ASSETS", str(tmp_path / "assets"))
    assert cli.main(["assets", "build", "--mesh", str(box_stl), "--name", "my-part", "--mass", "0.2"]) == 0
    assert "built 1 class(es)" in capsys.readouterr().out
    assert objects.registered(tmp_path / "assets" / "objects") == ("my-part",)


def test_cli_max_faces_is_bounded_and_its_help_states_the_default(capsys):
    assert cli.main(["assets", "build", "--mesh", "x.stl", "--name", "x", "--mass", "1", "--max-faces", "3"]) == 2
    assert "--max-faces must be >= 4, got 3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["assets", "build", "--help"])
    assert f"default {assets_build.MAX_FACES}" in " ".join(capsys.readouterr().out.split())
