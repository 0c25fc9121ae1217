"""Every benchmark of the project, in one table: ``rb bench NAME`` runs one, ``rb bench --list`` lists them.

:data:`BENCHMARKS` maps each name to its function (in the family modules of this package) and the options it reads;
:data:`SCRIPTS` lists the analysis tools that stay scripts under ``benchmarks/``. Each benchmark returns a JSON-ready
dict, stamped with its name, the date and the machine. Figures are recorded in docs/BENCHMARKS.md with the card,
command and date; nothing here asserts a timing. The family modules import JAX, MuJoCo and the project's floors
inside their functions, so that listing the benchmarks (every ``rb`` start) stays cheap; the ``--gripper`` options
read the gripper registry of :mod:`sim.grippers` (``--collision`` that of :mod:`sim.collision_models`), which
import neither.
"""

import json
from collections.abc import Sequence
from pathlib import Path

from rb.arguments import bounded
from rb.bench import (
    assets,
    candidates,
    end_to_end,
    heightmap,
    piles,
    planning,
    scoring,
    settle,
    settle_peers,
    settle_sweep,
)
from rb.bench.registry import Arg, Benchmark, Script, arg, stamp
from rbcore.errors import ConfigError, unknown
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, collision_model
from sim.grippers import DEFAULT_GRIPPER, gripper

__all__ = ["BENCHMARKS", "SCRIPTS", "Arg", "Benchmark", "Script", "get", "listing", "main", "run"]

_COUNT = bounded(1)  # sizes, counts and processes
_SEED = bounded(0)
_WORKERS = arg("--workers", "processes (default: all cores)", type=int, default=None, action=_COUNT)
_BATCH = arg("--batch", "batch size", type=int, default=64, action=_COUNT)
_CLASSES = arg("--classes", "object classes (default: the targets)", nargs="+", default=None)
_PILES = "configs/piles.py"


def _gripper(help: str) -> Arg:
    """``--gripper``: a registry name, resolved by the parser (the benchmark gets the spec; an unknown name gets the
    registry's error)."""
    return arg("--gripper", help, default=DEFAULT_GRIPPER, type=gripper)


BENCHMARKS: dict[str, Benchmark] = {
    b.name: b
    for b in (
        Benchmark(
            "piles",
            "pile generation with MuJoCo C in a process pool and in one process: piles/s",
            piles.bench_piles,
            (arg("--n", "piles", type=int, default=32, action=_COUNT), _WORKERS),
            config=_PILES,
        ),
        Benchmark(
            "piles-mjx",
            "MJX-batched piles of one composition: compile time and steady piles/s",
            piles.bench_piles_mjx,
            (_BATCH,),
            config=_PILES,
        ),
        Benchmark(
            "piles-mjx-steps",
            "MJX env-steps/s of the pile model mid-drop, and its compile time",
            piles.bench_piles_mjx_steps,
            (_BATCH, arg("--n", "steps", type=int, default=32, dest="n_steps", action=_COUNT)),
            config=_PILES,
        ),
        Benchmark(
            "settle",
            "settles/s of a batched settle engine (MJX or MuJoCo Warp) and of MuJoCo C in a warmed pool, and their "
            "resting-face agreement",
            settle.bench_settle,
            (
                arg("--n", "drops per class", type=int, default=32, action=_COUNT),
                _BATCH,
                _CLASSES,
                _WORKERS,
                arg("--engine", "the batched engine timed", choices=settle.BATCHED, default="mjx"),
                arg(
                    "--c-drops",
                    "first drops also settled by MuJoCo C, for the agreement (default: 200 per worker)",
                    type=int,
                    default=None,
                    action=_COUNT,
                ),
                arg(
                    "--devices",
                    "local devices (JAX's for mjx, CUDA GPUs for warp) the drops are split over, each running "
                    "--batch slots on its contiguous part (default 0: all)",
                    type=int,
                    default=0,
                    action=bounded(0),
                ),
            ),
        ),
        Benchmark(
            "settle-sweep",
            "MJX (or Warp) settles/s under drop-physics variants and their agreement with MuJoCo C (or env-steps/s)",
            settle_sweep.bench_settle_sweep,
            (
                arg("--n", "drops per class", type=int, default=40960, action=_COUNT),
                arg("--batch", "MJX slots", type=int, default=16384, action=_COUNT),
                arg("--classes", "object classes", nargs="+", default=["003_cracker_box"]),
                arg(
                    "--variant",
                    "NAME:KEY=VALUE,... of sim.drops.batched_config (repeatable)",
                    action="append",
                    default=[],
                ),
                arg(
                    "--workers",
                    "processes of the MuJoCo C reference (default: all cores)",
                    type=int,
                    default=None,
                    action=_COUNT,
                ),
                arg("--reference", "KEY=VALUE,... overrides of the MuJoCo C reference physics", default=""),
                arg(
                    "--step-cost",
                    "time this many steps per variant instead of settling",
                    type=int,
                    default=0,
                    action=bounded(0),
                ),
                arg(
                    "--tail-shrink",
                    "SettleEngine tail_shrink (1: no tail stages)",
                    type=int,
                    default=None,
                    action=_COUNT,
                ),
                arg("--min-tail-batch", "SettleEngine min_tail_batch", type=int, default=512, action=_COUNT),
                arg("--engine", "the batched engine swept", choices=settle.BATCHED, default="mjx"),
            ),
        ),
        Benchmark(
            "settle-peers",
            "settles/s of MuJoCo C (one process) and PyBullet (one core) on the same drops (needs pybullet)",
            settle_peers.bench_settle_peers,
            (arg("--n", "drops per class", type=int, default=200, action=_COUNT), _CLASSES),
        ),
        Benchmark(
            "candidates",
            "a pile's reorientation candidates settled through planar groups against direct simulation",
            candidates.bench_candidates,
            (
                arg("--n", "piles", type=int, default=32, dest="n_piles", action=_COUNT),
                _CLASSES,
                _WORKERS,
                arg("--check", "candidates per pile simulated directly", type=int, default=200, action=_COUNT),
                arg(
                    "--mjx-batch",
                    "also settle every candidate with MJX in this many slots",
                    type=int,
                    default=0,
                    action=bounded(0),
                ),
                arg(
                    "--piles", "pile folder (default: simulate each pile)", default=None, dest="pile_dir", metavar="DIR"
                ),
            ),
        ),
        Benchmark(
            "heightmap",
            "ray-cast heightmap and depth camera times on the default task scene",
            heightmap.bench_heightmap,
            (arg("--n", "repetitions", type=int, default=32, action=_COUNT),),
        ),
        Benchmark("assets", "rebuilds every YCB class into a temporary folder: seconds", assets.bench_assets),
        Benchmark(
            "plan",
            "IK solve rate and time, collision checks/s and RRT-Connect queries on the CPU",
            planning.bench_plan,
            (
                arg("--n-ik", "IK poses per gripper and mode", type=int, default=1000, action=_COUNT),
                arg("--n-checks", "collision checks", type=int, default=20000, action=_COUNT),
                arg("--n-queries", "RRT-Connect queries", type=int, default=20, action=_COUNT),
                arg(
                    "--collision",
                    f"the robot's collision model: {', '.join(COLLISION_MODELS)} (default {DEFAULT_COLLISION_MODEL})",
                    default=DEFAULT_COLLISION_MODEL,
                    type=collision_model,
                ),
            ),
        ),
        Benchmark(
            "pipeline",
            "the heuristic pipeline on evaluation piles: success rates, planning times, checks/s",
            end_to_end.bench_pipeline,
            (
                arg("--n", "tasks", type=int, default=50, action=_COUNT),
                arg("--first-seed", "first task seed", type=int, default=1000, action=_SEED),
                arg("--face", "goal face, or cycle: the faces in turn", default="cycle"),
                _gripper("gripper"),
                arg("--seed", "run seed", type=int, default=0, action=_SEED),
                arg(
                    "--piles", "pile folder (default: simulate each pile)", default=None, dest="pile_dir", metavar="DIR"
                ),
                arg("--per-task", "also list every task's result", action="store_true"),
            ),
            config="rb.pipeline:default_config",
        ),
        Benchmark(
            "scorer",
            "scorer latency and training samples/s (random weights), or latency of exported scorers",
            scoring.bench_scorer,
            (
                _BATCH,
                arg(
                    "--scorers",
                    "time these exported scorer folders instead (no training)",
                    nargs="+",
                    default=None,
                    metavar="DIR",
                ),
            ),
            config="configs/pickable.py",
        ),
        Benchmark(
            "selection",
            "the learned selection's scoring time on real evaluation tasks",
            scoring.bench_selection,
            (
                arg("--n", "tasks", type=int, default=32, action=_COUNT),
                _gripper("gripper whose scorers are timed"),
                arg(
                    "--cores",
                    "pin to this many CPU cores before JAX starts (e.g. 1)",
                    type=int,
                    default=None,
                    action=_COUNT,
                ),
            ),
        ),
    )
}

SCRIPTS: dict[str, Script] = {
    s.path: s
    for s in (
        Script("benchmarks/compare_datasets.py", "label agreement of two datasets of the same units (e.g. C vs MJX)"),
        Script("benchmarks/diagnose_direct.py", "why direct pick-and-place cannot start: a funnel over pre-grasps"),
        Script("benchmarks/rest_fidelity.py", "executed rests of an rb eval folder against drops in other worlds"),
        Script("benchmarks/pick_diagnosis.py", "why no pile grasp of a reorient_pick failure can be picked"),
        Script("benchmarks/reorient_plan_diagnosis.py", "why the chosen poses of a reorient_plan failure do not plan"),
        Script("benchmarks/ray_scaling.py", "rb generate's samples/s against workers: process pool vs local Ray"),
        Script("benchmarks/scorer_on_dataset.py", "per-head AUROC of an exported scorer on a dataset split, per class"),
        Script("benchmarks/steps_per_drop.py", "steps per drop and faces: lower releases, shorter window tests"),
    )
}


def get(name: str) -> Benchmark:
    """The benchmark of this name; a :class:`ConfigError` listing the known ones otherwise."""
    if name not in BENCHMARKS:
        raise ConfigError(unknown("benchmark", name, BENCHMARKS))
    return BENCHMARKS[name]


def listing() -> str:
    """The benchmarks and scripts with their one-line help, for ``rb bench --list`` and ``rb bench --help``."""
    width = max(len(n) for n in BENCHMARKS)
    lines = ["benchmarks (rb bench NAME [options]; rb bench NAME --help):"]
    lines += [f"  {b.name:<{width}}  {b.help}" for b in BENCHMARKS.values()]
    lines.append("analysis scripts (python PATH --help):")
    lines += [f"  {s.path}: {s.help}" for s in SCRIPTS.values()]
    return "\n".join(lines)


def run(name: str, argv: Sequence[str] = (), overrides: Sequence[str] = ()) -> tuple[dict, str | None]:
    """Runs benchmark ``name`` with its options ``argv``: (the stamped result, the --json path or None)."""
    b = get(name)
    result, json_path = b.call(argv, list(overrides))
    return stamp(name, result), json_path


def main(name: str | None, argv: Sequence[str], overrides: Sequence[str], list_only: bool = False) -> int:
    """``rb bench``: lists the benchmarks, prints a benchmark's config (``--config-help``), or runs one and prints
    (and writes) its JSON."""
    if list_only:
        print(listing())
        return 0
    if name is None:
        known = ", ".join(BENCHMARKS)
        raise ConfigError(f"`rb bench` needs a benchmark name (`rb bench --list` describes them); known: {known}")
    config_text = get(name).config_help(argv, overrides)
    if config_text is not None:
        print(config_text)
        return 0
    result, json_path = run(name, argv, overrides)
    text = json.dumps(result, indent=1)
    print(text)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(text + "\n")
    return 0
