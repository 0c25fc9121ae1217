"""The benchmark registry behind `rb bench`: every name reaches its function, errors name the known benchmarks."""

import inspect
import json
import os
import subprocess
import sys

import pytest

from rb import bench, cli
from rbcore.paths import REPO_ROOT
from sim.grippers import GRIPPERS

OLD_NAMES = (
    "piles",
    "piles-mjx",
    "piles-mjx-steps",
    "settle",
    "candidates",
    "heightmap",
    "assets",
    "scorer",
    "selection",
)


def test_every_benchmark_takes_what_its_options_and_config_give():
    assert set(OLD_NAMES) <= set(bench.BENCHMARKS)
    for name, b in bench.BENCHMARKS.items():
        assert b.name == name and b.help and not b.help.endswith(".")
        kwargs, json_path = b.arguments([], [])
        assert json_path is None
        inspect.signature(b.function).bind(**kwargs)  # raises where an option or the config has no parameter
        assert ("config" in kwargs) == (b.config is not None), name


def test_options_map_onto_the_functions_parameters():
    kwargs, _ = bench.get("candidates").arguments(["--n", "3", "--piles", "data/p", "--mjx-batch", "8"], [])
    assert (kwargs["n_piles"], kwargs["pile_dir"], kwargs["mjx_batch"], kwargs["check"]) == (3, "data/p", 8, 200)
    kwargs, _ = bench.get("piles-mjx-steps").arguments(["--n", "5"], ["n_objects=2"])
    assert kwargs["n_steps"] == 5 and kwargs["config"].n_objects == 2
    kwargs, _ = bench.get("pipeline").arguments(["--per-task"], ["primitives.ik_restarts=4"])
    assert kwargs["per_task"] and kwargs["config"].primitives.ik_restarts == 4
    assert kwargs["overrides"] == ["primitives.ik_restarts=4"]
    assert kwargs["gripper"] is GRIPPERS["i_shape"]  # the default name, resolved by the parser
    kwargs, _ = bench.get("selection").arguments(["--gripper", "l_shape"], [])
    assert kwargs["gripper"] is GRIPPERS["l_shape"]
    assert "(default i_shape)" in bench.get("pipeline").parser().format_help()
    with pytest.raises(SystemExit):  # an option of another benchmark
        bench.get("heightmap").arguments(["--workers", "2"], [])


def test_rb_bench_runs_through_the_registry_and_keeps_its_json(tmp_path, capsys):
    out = tmp_path / "h.json"
    assert cli.main(["bench", "heightmap", "--n", "1", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r == json.loads(capsys.readouterr().out)
    assert set(r) == {
        "benchmark",
        "date",
        "machine",
        "heightmap_128x128_ms_median",
        "depth_320x240_ms_median",
        "repetitions",
    }
    assert r["benchmark"] == "heightmap" and r["repetitions"] == 1


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["bench", "nope"], "unknown benchmark 'nope'; known: piles, piles-mjx,"),
        (["bench"], "needs a benchmark name"),
        (["bench", "heightmap", "--config.n_objects=2"], "`rb bench heightmap` takes no --config overrides"),
        (["bench", "piles", "--config.n_objectz=2"], "unknown config field 'n_objectz'"),
        (["bench", "pipeline", "--n", "1", "--face", "up"], "unknown goal face 'up'; known: cycle, front"),
        (["bench", "pipeline", "--n", "1", "--gripper", "v"], "unknown gripper 'v'; known: i_shape, l_shape"),
    ],
)
def test_bad_benchmark_input_exits_2_with_one_line(argv, words, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
    if argv[1:] == ["nope"]:
        assert all(name in err for name in bench.BENCHMARKS)


def test_list_names_every_benchmark_and_every_script_of_benchmarks(capsys):
    assert cli.main(["bench", "--list"]) == 0
    text = capsys.readouterr().out
    for name, b in bench.BENCHMARKS.items():
        assert f"  {name} " in text and b.help in text
    scripts = {str(p.relative_to(REPO_ROOT)) for p in (REPO_ROOT / "benchmarks").glob("*.py")}
    assert scripts == set(bench.SCRIPTS)
    assert all(path in text and (REPO_ROOT / path).is_file() for path in bench.SCRIPTS)


def test_listing_the_benchmarks_imports_neither_jax_nor_mujoco():
    code = "import sys, rb.bench; rb.bench.listing(); print(sorted({'jax', 'mujoco'} & set(sys.modules)))"
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "[]"


def test_progress_lines_of_the_benchmarks_go_to_stderr():
    # `rb bench candidates` printed its rows on stdout before the JSON; every print of a family module now goes
    # through registry.progress (stderr), and only rb.bench.main writes stdout.
    import ast

    for path in sorted((REPO_ROOT / "rb" / "bench").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                to_stderr = any(k.arg == "file" and ast.unparse(k.value) == "sys.stderr" for k in node.keywords)
                assert to_stderr or path.name == "__init__.py", f"{path.name}:{node.lineno} prints to stdout"


def test_progress_goes_to_stderr(capsys):
    from rb.bench.registry import progress

    progress("candidates", {"pile": 0})
    out = capsys.readouterr()
    assert out.out == "" and "candidates {'pile': 0}" in out.err


def test_scorer_latency_total_is_never_below_its_parts(monkeypatch):
    # A machine that gets busier while it is timed: each MLP pass costs more than the one before. Timed in separate
    # loops (ConvNet + MLP first, MLP alone last), the MLP alone came out above the total.
    from types import SimpleNamespace

    import numpy as np

    from rb.bench import scoring

    now = [0.0]
    monkeypatch.setattr(scoring, "time", SimpleNamespace(perf_counter=lambda: now[0]))

    class BusierScorer:
        kind = "pickable"
        mlp_calls = 0

        def encode_scene(self, heightmap):
            now[0] += 0.001
            return np.zeros(8, np.float32)

        def score(self, scene, *args):
            if np.ndim(scene) == 2:
                self.encode_scene(scene)
            self.mlp_calls += 1
            now[0] += 0.010 * self.mlp_calls

    r = scoring.scorer_latency(BusierScorer(), repeats=5)
    assert r["total_ms"] >= r["score_only_ms"] and r["total_ms"] >= r["encode_scene_ms"]
    assert r["encode_scene_ms"] == 1.0 and r["candidates"] == 40_960


def test_rb_bench_assets_shows_each_class_as_it_builds(monkeypatch, capsys):
    # It ran silent for 200 s and more: one build of every class, its log dropped.
    from types import SimpleNamespace

    from sim import assets_build, objects

    built: list[str] = []

    def build_ycb(names, out_root, log):
        assert f"[{names[0]}] building" in capsys.readouterr().err  # named before it builds
        log(f"[{names[0]}] coacd: 3 hulls")
        built.extend(names)
        return [SimpleNamespace(name=n, seconds=1.0, n_hulls=3, max_hull_vertices=40) for n in names]

    monkeypatch.setattr(assets_build, "build_ycb", build_ycb)
    result = bench.get("assets").function()
    assert built == list(objects.YCB_CLASSES) and set(result["per_class"]) == set(built)
    err = capsys.readouterr().err
    assert f"[{built[-1]}] coacd: 3 hulls" in err and f"{len(built)}/{len(built)}" in err


def test_rb_bench_piles_mjx_names_each_stage_while_it_runs(monkeypatch, capsys):
    # Compilation takes minutes; only a line after it was printed, none during it or the two batches.
    from types import SimpleNamespace

    from rb.config import load_config
    from sim import pile_mjx

    seen: list[str] = []

    def stage_shown(word):
        err = capsys.readouterr().err
        assert word in err, f"no progress naming {word!r} while it runs: {err!r}"
        seen.append(word)

    class FakeSimulator:
        def __init__(self, classes, config):
            stage_shown("model")

        def compile(self, batch):
            stage_shown(f"compile for batch {batch}")
            return 0.5

        def simulate_batch(self, seeds):
            stage_shown("first batch" if seeds[0] == 0 else "timed batch")
            return [SimpleNamespace(sim_time=2.0, settled=True) for _ in seeds]

    monkeypatch.setattr(pile_mjx, "MjxPileSimulator", FakeSimulator)
    result = bench.get("piles-mjx").function(batch=2, config=load_config("piles"))
    assert seen == ["model", "compile for batch 2", "first batch", "timed batch"] and result["unsettled"] == 0
    assert "4/4" in capsys.readouterr().err
