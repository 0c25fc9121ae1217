"""The `rb` command line end to end on tiny sizes: demo/show pictures, pile generation, assets, errors, help."""

import json
from pathlib import Path

import pytest

from rb import cli

TINY_PILES = ["--config.n_objects=2", "--config.max_settle_time=1.0"]


def _png_ok(path: Path) -> bool:
    return path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 500


def test_demo_prints_the_summary_and_writes_pictures(tmp_path, capsys):
    assert cli.main(["demo", "--no-pipeline", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert f"task {cli.DEMO_TASK}" in text and "<- target" in text and "goal:" in text
    for name in ("heightmap", "depth", "mask", "target_depth", "scene_overview", "scene_pile", "scene_shelf"):
        assert _png_ok(tmp_path / f"{name}.png"), name


def test_show_renders_one_view_with_the_l_gripper(tmp_path):
    assert (
        cli.main(["show", "--task", "1003:left", "--gripper", "l_shape", "--views", "pile", "--out", str(tmp_path)])
        == 0
    )
    assert _png_ok(tmp_path / "scene_pile.png") and not (tmp_path / "scene_overview.png").exists()


def test_show_without_opengl_says_how_to_install(tmp_path, monkeypatch, capsys):
    from rbcore.errors import RenderError
    from sim import render

    def no_gl(*args, **kwargs):
        raise RenderError(f"no OpenGL backend for MuJoCo's renderer (MUJOCO_GL=none): test; {render.INSTALL_HINT}")

    monkeypatch.setattr(render, "render_scene", no_gl)
    assert cli.main(["show", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no OpenGL backend" in err and "apt-get install" in err
    assert _png_ok(tmp_path / "heightmap.png"), "the ray-cast images need no OpenGL"


def test_generate_piles_then_resume_and_refuse_another_config(tmp_path, capsys):
    out = tmp_path / "piles"
    args = ["generate", "piles", "--n", "3", "--eval-fraction", "0.34", "--workers", "1", "--out", str(out)]
    assert cli.main(args + TINY_PILES) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["generated"] == 3 and summary["splits"] == {"train": [0, 2], "eval": [1000, 1001]}
    assert cli.main(args + TINY_PILES) == 0
    assert json.loads(capsys.readouterr().out)["kept_from_before"] == 3
    assert cli.main([*args, "--config.n_objects=3"]) == 2
    assert "another run" in capsys.readouterr().err


def test_pile_folder_feeds_show(tmp_path, capsys):
    out = tmp_path / "piles"
    cli.main(["generate", "piles", "--n", "6", "--workers", "1", "--out", str(out), *TINY_PILES])
    capsys.readouterr()
    assert (
        cli.main(["demo", "--no-pipeline", "--task", "1000:right", "--piles", str(out), "--out", str(tmp_path / "d")])
        == 0
    )
    said = capsys.readouterr().out  # the pitcher slid out of the original's pile box and was removed
    assert "pile seed 1000, 1 objects" in said and "019_pitcher_base" in said
    assert cli.main(["demo", "--no-pipeline", "--task", "1005:right", "--piles", str(out)]) == 2
    assert "no pile with seed 1005" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["generate", "piles", "--config", "nope.py"], "not found; configs/ has"),
        (["generate", "piles", "--config.n_objectz=2"], "unknown config field 'n_objectz'"),
        (["generate", "piles", "--n", "0"], "--n must be >= 1"),
        (["demo", "--task", "12:up"], "unknown goal face 'up'"),
        (["assets", "build", "--mesh", "/no/such/file.stl", "--name", "x", "--mass", "0.1"], "does not exist"),
        (["assets", "build", "--mesh", "/no/such/file.stl"], "needs --name and --mass"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(argv, words, capsys):
    assert cli.main(argv) == 2
    assert words in capsys.readouterr().err


def test_assets_list_and_build_skips_existing(capsys):
    assert cli.main(["assets", "list"]) == 0
    listing = capsys.readouterr().out
    assert "035_power_drill" in listing and "036_wood_block" in listing
    assert cli.main(["assets", "build", "--only", "004_sugar_box"]) == 0
    assert "already built" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["assets"],
        ["assets", "build"],
        ["generate", "piles"],
        ["demo"],
        ["show"],
        ["run"],
        ["bench"],
        ["bench", "plan"],
    ],
)
def test_every_command_has_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    assert e.value.code == 0
    assert "usage: rb" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["run", "--seed", "-1", "--no-pictures"], "--seed must be >= 0, got -1"),
        (["demo", "--seed", "-2"], "--seed must be >= 0, got -2"),
        (["generate", "piles", "--out", "{tmp}", "--workers", "-1"], "--workers must be >= 1, got -1"),
        (["generate", "piles", "--out", "{tmp}", "--n", "-3"], "--n must be >= 1, got -3"),
        (
            ["generate", "piles", "--out", "{tmp}", "--eval-fraction", "1.5"],
            "--eval-fraction must be in [0, 1), got 1.5",
        ),
        (["generate", "pickable", "--out", "{tmp}", "--workers", "0"], "--workers must be >= 1, got 0"),
        (["eval", "--out", "{tmp}", "--seed", "-1"], "--seed must be >= 0, got -1"),
        (["eval", "--out", "{tmp}", "--repeats", "-1"], "--repeats must be >= 0, got -1"),
        (["eval", "--out", "{tmp}", "--workers", "-1"], "--workers must be >= 1, got -1"),
        (["bench", "piles", "--workers", "-1"], "--workers must be >= 1, got -1"),
        (["bench", "pipeline", "--seed", "-1"], "--seed must be >= 0, got -1"),
        (["bench", "candidates", "--n", "0"], "--n must be >= 1, got 0"),
        (["bench", "plan", "--n-ik", "0"], "--n-ik must be >= 1, got 0"),
        (["run", "--task=-5:front", "--no-pictures"], "bad task '-5:front': the seed must be >= 0"),
    ],
)
def test_bad_numbers_are_one_line_errors_before_any_work(argv, words, tmp_path, capsys):
    assert cli.main([a.replace("{tmp}", str(tmp_path / "out")) for a in argv]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


def _numeric_options(parser, prog="rb"):
    """(command, option, action) of every int or float option of the `rb` parser and of every benchmark."""
    import argparse

    from rb import bench

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _numeric_options(sub, f"{prog} {name}")
        elif action.type in (int, float):
            yield prog, action.option_strings[0], action
    if prog == "rb":
        for name, b in bench.BENCHMARKS.items():
            yield from _numeric_options(b.parser(), f"rb bench {name}")


def test_every_numeric_option_is_bounded():
    from rb.arguments import BoundedAction

    options = list(_numeric_options(cli.build_parser()))
    assert len(options) > 20
    unbounded = [f"{prog} {flag}" for prog, flag, a in options if not isinstance(a, BoundedAction)]
    assert unbounded == ["rb assets build --mass"]  # sim.assets_build checks the mass, with its own message


def test_a_value_that_begins_with_a_dash_gets_the_equals_hint(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--task", "-5:front"])
    assert e.value.code == 2
    assert "write --task=-5:front" in capsys.readouterr().err


def test_the_name_rule_in_the_help_is_the_one_enforced(capsys):
    assert cli.main(["assets", "build", "--mesh", "/no/such/part.stl", "--name", "my.part", "--mass", "0.1"]) == 2
    err = capsys.readouterr().err
    rule = err.split("use ", 1)[1].strip()
    with pytest.raises(SystemExit):
        cli.main(["assets", "build", "--help"])
    assert rule in " ".join(capsys.readouterr().out.split())


def test_importing_mjx_prints_nothing_on_stdout():
    # mujoco.mjx prints "Failed to import warp: ..." on stdout; the project imports it through sim.mjx_import.
    import os
    import subprocess
    import sys

    from rbcore.paths import REPO_ROOT

    code = "import sim.pile_mjx, sim.settle_mjx, rb.bench.settle_sweep"
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout == ""
    direct = [
        str(p.relative_to(REPO_ROOT))
        for d in ("rbcore", "sim", "plan", "learn", "rb")
        for p in (REPO_ROOT / d).rglob("*.py")
        if p.name != "mjx_import.py"
        and ("from mujoco import mjx" in p.read_text() or "import mujoco.mjx" in p.read_text())
    ]
    assert direct == []


def test_help_and_parsing_import_neither_mujoco_nor_jax():
    # With MUJOCO_GL=osmesa and no libOSMesa, `import mujoco` itself fails: `rb --help` must not need it.
    import os
    import subprocess
    import sys

    from rbcore.paths import REPO_ROOT

    code = """
import sys
from rb import cli
helps = (["--help"], ["run", "--help"], ["demo", "--help"], ["show", "--help"], ["eval", "--help"],
         ["generate", "piles", "--help"], ["train", "--help"], ["bench", "--help"], ["bench", "pipeline", "--help"])
for argv in helps:
    try:
        cli.main(argv)
    except SystemExit:
        pass
cli.build_parser().parse_args(["run", "--task", "1003:right", "--method", "heuristic", "--seed", "3"])
print(sorted({"mujoco", "jax", "flax"} & set(sys.modules)))
"""
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "MUJOCO_GL": "osmesa"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_a_missing_gl_backend_is_one_line_with_the_install_hint(tmp_path, monkeypatch, capsys):
    import ctypes.util

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    assert cli.main(["run", "--no-pictures"]) == 2
    err = capsys.readouterr().err
    assert "MUJOCO_GL=osmesa" in err and "apt-get install libosmesa6" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["dataset", str(tmp_path)]) == 2  # needs no MuJoCo: its own error, not the GL one
    assert "MUJOCO_GL" not in capsys.readouterr().err


def test_an_unknown_method_gets_the_registrys_error(capsys):
    from rb.reorient_methods import BASE_METHODS, METHODS

    assert cli.main(["run", "--method", "nope", "--no-pictures"]) == 2
    err = capsys.readouterr().err
    assert "unknown reorientation method 'nope'; known:" in err and all(m in err for m in METHODS)
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = capsys.readouterr().out
    assert all(m in text for m in BASE_METHODS)


def _options(parser, prog="rb"):
    """(command, option, action) of every option of the `rb` parser, its subcommands and every benchmark."""
    import argparse

    from rb import bench

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _options(sub, f"{prog} {name}")
        elif action.option_strings:
            yield prog, action.option_strings[-1], action
    if prog == "rb":
        for name, b in bench.BENCHMARKS.items():
            yield from _options(b.parser(), f"rb bench {name}")


def test_every_option_has_help_and_rb_bench_help_says_what_each_benchmark_does(capsys):
    from rb import bench

    missing = [f"{prog} {flag}" for prog, flag, a in _options(cli.build_parser()) if not (a.help or "").strip()]
    assert missing == []
    with pytest.raises(SystemExit):
        cli.main(["bench", "--help"])
    text = capsys.readouterr().out
    assert all(f"  {name} " in text and b.help in text for name, b in bench.BENCHMARKS.items())


@pytest.mark.parametrize(
    ("argv", "source", "field"),
    [
        (["generate", "piles", "--config.n_objects=3"], "configs/piles.py", "n_objects"),
        (["generate", "pickable"], "configs/pickable_data.py", "candidates_per_unit"),
        (["train", "--config", "configs/reorientable.py"], "configs/reorientable.py", "model.grasp_world"),
        (["eval", "--config.primitives.ik_restarts=4"], "rb.pipeline.default_config()", "primitives.ik_restarts"),
        (["bench", "piles", "--config.n_objects=3"], "configs/piles.py", "n_objects"),
        (["bench", "pipeline"], "rb.pipeline.default_config()", "primitives.ik_restarts"),
    ],
)
def test_config_help_prints_the_resolved_config_and_exits(argv, source, field, capsys):
    from rb.config import apply_overrides, load_config

    assert cli.main([*argv, "--config-help"]) == 0  # the options a run requires (--out, --workdir) are not asked
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{source}: ") and "--config.FIELD=VALUE" in lines[0]
    values = {k.strip(): v for k, v in (line.split(" = ", 1) for line in lines[1:])}
    assert field in values
    if source == "configs/piles.py":
        assert values["n_objects"] == "3" and values["drop_height"] == repr(load_config("piles").drop_height)
    if argv[0] == "eval":
        assert values["primitives.ik_restarts"] == "4"
    apply_overrides(load_config("piles"), ["n_objects=3"])  # the names it lists are the override names


def test_show_prints_the_task_summary(tmp_path, capsys):
    assert cli.main(["show", "--task", "1000:front", "--views", "pile", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "task 1000:front:0 with gripper i_shape: pile seed 1000" in out and "<- target" in out and "goal:" in out
