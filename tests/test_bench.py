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
