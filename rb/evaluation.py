"""``rb eval``: the paper's evaluation protocol, as one resumable command.

* **Task set**: task seeds 0-199 x goal faces (front, right, left) = 600 tasks. Task seed ``s`` uses evaluation
  pile ``1000 + s`` and a target drawn from the seed among its target-class objects whose top-down visibility
  exceeds 0.95 (:func:`sim.task.choose_target`, the same target for the three faces); the goal slot along the
  shelf row is drawn from the pile seed and the target. The set is built once and cached in the output folder
  (``tasks.json``, with the piles under ``piles/`` unless a pile folder is given).
* **Direct filter**: direct pick-and-place is planned (and, where it plans, executed) on every task, with run seed
  :data:`DIRECT_SEED`; the tasks where it does not plan are *kept*: they need a reorientation.
* **Methods** (:data:`rb.reorient_methods.METHODS`) run on the kept tasks, once per run seed, straight to the
  reorientation.

Every (task, gripper, method, run seed) is one unit of work, run in a process pool; each finished unit is appended
to ``results.jsonl`` as one JSON line, so a killed run (even ``kill -9``) resumes where it stopped: a rerun of the
same command skips the units already there (a line cut off by the kill is dropped first). The settings the results
depend on (layout, pipeline config, pile source, and each method's own config block) are kept in
``settings.json``; resuming with other settings is an error, while a method new to the folder adds its block, so
methods can be evaluated one after another on the same kept tasks. A unit that raises is recorded with
``failure_stage = "error"`` and its message instead of stopping the run.
At the end the tables in the paper's format, plots and a Markdown report are written (:mod:`rb.eval_report`), over
the units of this invocation.
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from ml_collections import ConfigDict
from tqdm import tqdm

from rb.eval_records import DIRECT
from rbcore.errors import ConfigError, RbError, SceneError, unknown
from sim.grippers import GripperSpec
from sim.pile_dataset import EVAL_SEED_START

N_TASK_SEEDS = 200
FIRST_EVAL_PILE = EVAL_SEED_START  # task seed s uses evaluation pile FIRST_EVAL_PILE + s
TASKS_FILE = "tasks.json"
RESULTS_FILE = "results.jsonl"
RUNS_FILE = "runs.jsonl"  # one line per invocation: command, date, machine, wall time, units run
SETTINGS_FILE = "settings.json"  # what the results depend on besides the units: a resume must match it
DIRECT_SEED = 0  # the direct filter's run seed, whatever --seed is, so that every run keeps the same tasks


@dataclass(frozen=True)
class EvalTask:
    """One task of the evaluation set.

    Attributes:
      task_seed: 0-199.
      face: Goal face.
      pile_seed: The evaluation pile (``1000 + task_seed``).
      target: Index of the target among the pile's objects.
      target_class: Its class.
    """

    task_seed: int
    face: str
    pile_seed: int
    target: int
    target_class: str

    @property
    def name(self) -> str:
        """``SEED:FACE`` with the task seed (not the pile seed)."""
        return f"{self.task_seed}:{self.face}"


def parse_task_range(text: str) -> range:
    """``A:B`` (task seeds A .. B-1) or ``A`` (one seed), within 0-199; raises ConfigError otherwise."""
    parts = text.split(":")
    try:
        if len(parts) == 1:
            lo, hi = int(parts[0]), int(parts[0]) + 1
        elif len(parts) == 2:
            lo, hi = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise ConfigError(f"bad task range {text!r}: expected A:B with task seeds A..B-1, e.g. 0:200") from None
    if not 0 <= lo < hi <= N_TASK_SEEDS:
        raise ConfigError(f"task range {text!r} is outside 0:{N_TASK_SEEDS} (task seeds 0-{N_TASK_SEEDS - 1})")
    return range(lo, hi)


@dataclass(frozen=True)
class EvalSpec:
    """What one ``rb eval`` run evaluates (validated by :func:`validate`).

    Attributes:
      out: Output folder.
      grippers: The grippers (resolved where the names come in: ``rb eval --gripper``).
      methods: Reorientation method names (none: the direct filter alone).
      tasks: Task seeds.
      seeds: Run seeds of the methods.
      pile_dir: A pile folder (``rb generate piles``), or None to simulate the evaluation piles into ``out/piles``.
      layout: Shelf layout (:data:`sim.shelf.LAYOUTS`).
      config: The pipeline config (:func:`rb.pipeline.default_config` with overrides).
      workers: Processes.
    """

    out: Path
    grippers: tuple[GripperSpec, ...]
    methods: tuple[str, ...]
    tasks: range
    seeds: tuple[int, ...]
    pile_dir: Path | None
    layout: str
    config: ConfigDict
    workers: int


def validate(spec: EvalSpec) -> None:
    """One-line errors for bad input, before any work is done."""
    from rb import pipeline, reorient_methods
    from sim import shelf

    for m in spec.methods:
        if m not in reorient_methods.METHODS:
            raise ConfigError(unknown("method", m, reorient_methods.METHODS))
    if spec.tasks.start < 0 or spec.tasks.stop > N_TASK_SEEDS or len(spec.tasks) == 0:
        raise ConfigError(f"task seeds must lie in 0-{N_TASK_SEEDS - 1}, got {spec.tasks.start}:{spec.tasks.stop}")
    if spec.pile_dir is not None and not spec.pile_dir.is_dir():
        raise SceneError(f"pile folder {spec.pile_dir} does not exist; make it with `rb generate piles --out DIR`")
    if spec.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {spec.workers}")
    if not spec.seeds:
        raise ConfigError("at least one run seed is needed")
    shelf.layout_config(spec.layout)
    pipeline.validate_config(spec.config)
    if any(reorient_methods.base_method(m) == "reorientbot" for m in spec.methods):
        from rb import selection

        for g in spec.grippers:  # the scorers' errors (missing, other gripper or kind) before any work
            selection.load_scorers(g, str(spec.config.methods.reorientbot.scorers))


def _pile_path(folder: Path, seed: int) -> Path:
    return folder / "eval" / f"pile_{seed:06d}.json"


def _load_pile(pile_seed: int, pile_dir: str | None, own_dir: str):
    """A pile from the given pile folder, or from ``own_dir`` (simulated and saved there the first time)."""
    from sim import pile as pile_lib
    from sim import task

    if pile_dir is not None:
        return _same_pile_config(task.load_or_make_pile(pile_seed, Path(pile_dir)), pile_dir)
    path = _pile_path(Path(own_dir), pile_seed)
    if path.is_file():
        return _same_pile_config(pile_lib.Pile.load(path), own_dir)
    p = pile_lib.simulate_pile(pile_seed)
    p.save(path)
    return p


@functools.cache
def _pile_config() -> dict[str, Any]:
    """Today's pile config (:func:`sim.pile.default_config`) as plain JSON types: what the piles must be made with."""
    from sim import pile as pile_lib

    return pile_lib.config_dict(pile_lib.default_config())


def _same_pile_config(p, folder: str):
    """The pile, if it was simulated with today's pile config (:func:`_pile_config`); else ConfigError."""
    now = _pile_config()
    differ = sorted(k for k in now.keys() | p.config.keys() if now.get(k) != p.config.get(k))
    if differ:
        raise ConfigError(
            f"pile {p.seed} in {folder} was simulated with another pile config ({', '.join(differ)} differ); "
            "remake the piles or use another --out"
        )
    return p


def _task_worker(args: tuple[int, str | None, str]) -> dict[str, Any]:
    """Pile (simulated and saved, or loaded) and target of one task seed."""
    seed, pile_dir, own_dir = args
    from sim import shelf, task

    pile_seed = FIRST_EVAL_PILE + seed
    p = _load_pile(pile_seed, pile_dir, own_dir)
    try:
        target = task.choose_target(p, task.Task(pile_seed, shelf.FACES[0]))
    except SceneError as e:
        return {"task_seed": seed, "pile_seed": pile_seed, "error": str(e)}
    return {"task_seed": seed, "pile_seed": pile_seed, "target": target, "target_class": p.classes[target]}


def build_task_set(spec: EvalSpec, progress: bool = True) -> list[EvalTask]:
    """The evaluation tasks of ``spec.tasks`` (cached in ``out/tasks.json``; piles simulated once)."""
    from sim import shelf

    cache = spec.out / TASKS_FILE
    known: dict[int, dict[str, Any]] = {}
    if cache.is_file():
        raw = json.loads(cache.read_text())
        if raw.get("pile_dir") != (str(spec.pile_dir) if spec.pile_dir else None):
            raise ConfigError(f"{cache} was built from other piles ({raw.get('pile_dir')}); use another --out")
        known = {int(t["task_seed"]): t for t in raw["tasks"]}
    todo = [s for s in spec.tasks if s not in known]
    if todo:
        args = [(s, str(spec.pile_dir) if spec.pile_dir else None, str(spec.out / "piles")) for s in todo]
        bar = tqdm(total=len(todo), desc="task set", disable=not progress, unit="pile")
        for row in _pool_map(_task_worker, args, spec.workers):
            known[int(row["task_seed"])] = row
            bar.update()
        bar.close()
        spec.out.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp")
        tmp.write_text(
            json.dumps(
                {
                    "pile_dir": str(spec.pile_dir) if spec.pile_dir else None,
                    "tasks": [known[s] for s in sorted(known)],
                },
                indent=1,
            )
        )
        os.replace(tmp, cache)
    tasks = []
    for s in spec.tasks:
        row = known[s]
        if "error" in row:
            continue  # a pile without a visible target-class object gives no task (reported in the summary)
        for face in shelf.FACES:
            tasks.append(EvalTask(s, face, int(row["pile_seed"]), int(row["target"]), str(row["target_class"])))
    return tasks


@dataclass(frozen=True)
class Unit:
    """One unit of work: a task with a gripper, a method (``direct``: the filter) and a run seed."""

    task: EvalTask
    gripper: GripperSpec
    method: str
    run_seed: int

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.task.name, self.gripper.name, self.method, self.run_seed)


def _unit_fields(unit: Unit) -> dict[str, Any]:
    """The fields naming a unit in its JSON line."""
    t = unit.task
    return {
        "task": t.name,
        "task_seed": t.task_seed,
        "face": t.face,
        "pile_seed": t.pile_seed,
        "target": t.target,
        "target_class": t.target_class,
        "gripper": unit.gripper.name,
        "method": unit.method,
        "run_seed": unit.run_seed,
    }


def _record(unit: Unit, r, wall: float) -> dict[str, Any]:
    """The JSON line of a finished unit (fields of :mod:`rb.eval_records`)."""
    direct = unit.method == DIRECT
    return {
        **_unit_fields(unit),
        "direct_planned": bool(r.direct),
        "direct_stage": r.direct_stage,
        "reoriented": bool(r.reoriented),
        "placed": bool(r.placed),
        "success": bool(r.success),
        "adds_success": bool(r.adds_success),
        "adds_auc": round(float(r.adds_auc), 4),
        "planning_s": None if r.reorient_planning_time is None else round(r.reorient_planning_time, 4),
        "execution_s": None if r.reorient_execution_time is None else round(r.reorient_execution_time, 3),
        "trajectory_rad": None if r.reorient_trajectory_length is None else round(r.reorient_trajectory_length, 3),
        "task_planning_s": round(r.planning_time, 4),
        "task_execution_s": round(r.execution_time, 3),
        "task_trajectory_rad": round(r.trajectory_length, 3),
        **_rest_fields(r.rest),
        "robot_contacts": int(r.robot_contacts),
        "contact_pairs": r.contact_pairs,
        "failure_stage": (r.direct_stage or r.failure_stage) if direct and not r.direct else r.failure_stage,
        "failure": r.failure,
        "wall_s": round(wall, 2),
    }


REST_FIELDS = (
    "rest_same_face",
    "rest_position_error_m",
    "rest_tilt_deg",
    "release_offset_m",
    "release_angle_deg",
    "rest_same_face_from_release",
    "rest_planned_pose",
    "rest_actual_pose",
    "rest_released_pose",
)


def _pose(p) -> list[float] | None:
    return None if p is None else [round(float(x), 6) for x in p]


def _rest_fields(rest) -> dict[str, Any]:
    """The record's fields of a :class:`sim.drops.RestAgreement` (all None when nothing was reoriented)."""
    if rest is None:
        return dict.fromkeys(REST_FIELDS)
    return {
        "rest_same_face": rest.same_face,
        "rest_position_error_m": round(rest.position_error, 4),
        "rest_tilt_deg": round(math.degrees(rest.tilt_error), 2),
        "release_offset_m": round(rest.release_offset, 4),
        "release_angle_deg": round(math.degrees(rest.release_angle), 2),
        "rest_same_face_from_release": rest.same_face_from_release,
        # The poses themselves, so that a folder's reorientations can be settled again in another drop world
        # (benchmarks/rest_fidelity.py --offline).
        "rest_planned_pose": _pose(rest.planned),
        "rest_actual_pose": _pose(rest.actual),
        "rest_released_pose": _pose(rest.released),
    }


_WORKER_STATE: dict[str, Any] = {}


def _init_worker(config_json: str, layout: str, pile_dir: str | None, own_dir: str) -> None:
    """Pool initializer: the config, layout and where the piles are, once per process."""
    from sim import shelf

    _WORKER_STATE["config"] = ConfigDict(json.loads(config_json))
    _WORKER_STATE["shelf"] = shelf.layout_config(layout)
    _WORKER_STATE["piles"] = (pile_dir, own_dir)


def _unit_worker(unit: Unit) -> dict[str, Any]:
    from rb import pipeline
    from sim import task

    t0 = time.perf_counter()
    t = unit.task
    try:
        p = _load_pile(t.pile_seed, *_WORKER_STATE["piles"])
        ts = task.build_task_scene(
            task.Task(t.pile_seed, t.face, t.target), unit.gripper, pile=p, shelf_config=_WORKER_STATE["shelf"]
        )
    except Exception as e:
        return _error_record(unit, f"{type(e).__name__}: {e}", time.perf_counter() - t0)
    direct = unit.method == DIRECT
    try:
        r = pipeline.run_task(
            ts,
            method=None if direct else unit.method,
            seed=unit.run_seed,
            config=_WORKER_STATE["config"],
            try_direct=direct,
        )
    except Exception as e:  # recorded, so that one bad unit neither stops nor blocks the run
        return _error_record(unit, f"{type(e).__name__}: {e}", time.perf_counter() - t0)
    return _record(unit, r, time.perf_counter() - t0)


def _error_record(unit: Unit, message: str, wall: float) -> dict[str, Any]:
    """The JSON line of a unit that raised: failed, ``failure_stage = "error"``."""
    return {
        **_unit_fields(unit),
        "direct_planned": False,
        "direct_stage": "",
        "reoriented": False,
        "placed": False,
        "success": False,
        "adds_success": False,
        "adds_auc": 0.0,
        "planning_s": None,
        "execution_s": None,
        "trajectory_rad": None,
        "task_planning_s": 0.0,
        "task_execution_s": 0.0,
        "task_trajectory_rad": 0.0,
        "robot_contacts": 0,
        "contact_pairs": "",
        "failure_stage": "error",
        "failure": message,
        "wall_s": round(wall, 2),
    }


def _pool_map(fn, items: Sequence, workers: int, initializer=None, initargs=()) -> Iterable:
    """Results of fn over items as they finish (in this process for one worker)."""
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for it in items:
            yield fn(it)
        return
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=get_context("spawn"), initializer=initializer, initargs=initargs
    ) as pool:
        futures = [pool.submit(fn, it) for it in items]
        for f in as_completed(futures):
            yield f.result()


def read_results(path: Path) -> list[dict[str, Any]]:
    """The records of a results file; a line cut off by a killed run is removed from the file first."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        with open(path, "r+b") as f:
            f.truncate(len(data))
    records = []
    for i, line in enumerate(data.decode().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise RbError(f"{path}:{i}: corrupt record ({e}); remove the line to resume") from None
    return records


def _run_units(spec: EvalSpec, units: list[Unit], done: dict, desc: str, progress: bool) -> int:
    """Runs the units not yet in ``done``, appending each record to the results file as it finishes.

    Returns:
      The number of units run.
    """
    todo = [u for u in units if u.key not in done]
    if not todo:
        return 0
    path = spec.out / RESULTS_FILE
    pile_dir = str(spec.pile_dir) if spec.pile_dir is not None else None
    initargs = (spec.config.to_json(), spec.layout, pile_dir, str(spec.out / "piles"))
    ok = n = 0
    for u in units:
        rec = done.get(u.key)
        if rec is not None:
            n += 1
            ok += rec["direct_planned"] if u.method == DIRECT else rec["success"]
    bar = tqdm(total=len(units), initial=len(units) - len(todo), desc=desc, disable=not progress, unit="task")
    label = "planned" if units[0].method == DIRECT else "success"
    with open(path, "a") as f:
        for rec in _pool_map(_unit_worker, todo, spec.workers, _init_worker, initargs):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            key = (rec["task"], rec["gripper"], rec["method"], rec["run_seed"])
            done[key] = rec
            n += 1
            ok += rec["direct_planned"] if rec["method"] == DIRECT else rec["success"]
            bar.update()
            bar.set_postfix_str(f"{label} {ok}/{n} ({100 * ok / n:.1f} %)")
    bar.close()
    return len(todo)


def evaluate(spec: EvalSpec, progress: bool = True, report: bool = True) -> dict[str, Any]:
    """Runs the evaluation (resuming what ``spec.out`` already holds); returns the run's summary.

    Returns:
      ``{"tasks": n, "kept": {gripper: n}, "wall_s": s, "report": path or None}``.
    """
    validate(spec)
    t0 = time.perf_counter()
    spec.out.mkdir(parents=True, exist_ok=True)
    _check_settings(spec)
    tasks = build_task_set(spec, progress)
    path = spec.out / RESULTS_FILE
    done = {(r["task"], r["gripper"], r["method"], r["run_seed"]): r for r in read_results(path)}
    kept: dict[str, int] = {}
    n_run = 0
    mine: list[Unit] = []
    for g in spec.grippers:
        direct = [Unit(t, g, DIRECT, DIRECT_SEED) for t in tasks]
        n_run += _run_units(spec, direct, done, f"{g.name} direct", progress)
        keep = [u.task for u in direct if not done[u.key]["direct_planned"]]
        kept[g.name] = len(keep)
        mine += direct
        for m in spec.methods:
            units = [Unit(t, g, m, s) for s in spec.seeds for t in keep]
            if units:
                n_run += _run_units(spec, units, done, f"{g.name} {m}", progress)
                mine += units
    wall = time.perf_counter() - t0
    run = {
        "command": _command_line(),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {spec.workers} workers",
        "wall_s": round(wall, 1),
        "units_run": n_run,
        "layout": spec.layout,
        "scene": spec.config.scene,
    }
    with open(spec.out / RUNS_FILE, "a") as f:
        f.write(json.dumps(run) + "\n")
    report_path = None
    if report:
        records = [done[u.key] for u in mine]
        seeds = ", ".join(str(s) for s in spec.seeds)
        tasks_line = f"task seeds {spec.tasks.start}-{spec.tasks.stop - 1} x 3 faces = {len(tasks)} tasks"
        report_path = _write_report(spec.out, records, {"tasks": tasks_line, "run seeds": seeds})
    return {"tasks": len(tasks), "kept": kept, "wall_s": round(wall, 1), "report": str(report_path or "")}


def _write_report(out: Path, records: list[dict[str, Any]], meta: dict[str, Any]) -> Path:
    """The report of ``records`` in ``out``, the folder's invocations listed after ``meta``."""
    from rb import eval_report, reorient_methods

    meta = dict(meta)
    for i, r in enumerate(read_runs(out), start=1):
        meta[f"run {i}"] = (
            f"`{r['command']}` ({r['date']}; {r['machine']}; {r['wall_s']} s; {r['units_run']} units; "
            f"layout {r['layout']}, scene {r['scene']})"
        )
    return eval_report.write_report(records, out, meta, reorient_methods.variant_bases())


def report_folder(out: Path) -> Path:
    """Writes the report of every record in an evaluation folder (``rb eval --report-only``), running nothing.

    Raises:
      ConfigError: The folder holds no results.
    """
    path = Path(out) / RESULTS_FILE
    if not path.is_file():
        raise ConfigError(f"{out} holds no {RESULTS_FILE}; run `rb eval --out {out}` first")
    records = read_results(path)
    seeds = sorted({r["run_seed"] for r in records if r["method"] != DIRECT})
    tasks = {r["task"] for r in records if r["method"] == DIRECT}
    meta = {"tasks": f"{len(tasks)} tasks (every record of the folder)", "run seeds": ", ".join(map(str, seeds))}
    return _write_report(Path(out), records, meta)


def _command_line() -> str:
    """The invocation, as ``rb ...``, whether it came through the ``rb`` script or ``python -m rb.cli``."""
    entry = sys.argv[0].replace("\\", "/") if sys.argv else ""
    if entry.endswith(("/rb", "rb/cli.py", "rb/__main__.py")) or entry == "rb":
        return " ".join(["rb", *sys.argv[1:]])
    return "rb eval"


def _settings(spec: EvalSpec) -> dict[str, Any]:
    """What the results depend on: the shared settings, and each method's own config block (its variant's, with the
    variant's overrides applied)."""
    from rb import reorient_methods

    config = json.loads(spec.config.to_json())
    methods = config.pop("methods")
    return {
        "layout": spec.layout,
        "pile_dir": str(spec.pile_dir) if spec.pile_dir else None,
        "pile_config": _pile_config(),
        "config": config,
        "methods": {m: reorient_methods.method_settings(m, methods) for m in spec.methods},
    }


def _check_settings(spec: EvalSpec) -> None:
    """Writes ``settings.json`` on a first run; raises ConfigError if a resume's settings differ.

    A method not evaluated in the folder before adds its block, so a folder can gain methods; a method already
    there must come with the same block, and the shared settings (layout, piles and their config, pipeline) must
    match: a folder written before the pile config was recorded is refused (``pile_config`` differs).
    """
    path = spec.out / SETTINGS_FILE
    now = json.loads(json.dumps(_settings(spec)))
    if not path.is_file():
        if (spec.out / RESULTS_FILE).is_file():
            raise ConfigError(f"{spec.out} holds results but no {SETTINGS_FILE}; use another --out")
        path.write_text(json.dumps(now, indent=1) + "\n")
        return
    before = _upgrade_settings(json.loads(path.read_text()), spec.out)
    keys = sorted(k for k in now if k != "methods" and before.get(k) != now[k])
    keys += [f"methods.{m}" for m, block in now["methods"].items() if before["methods"].get(m, block) != block]
    if keys:
        raise ConfigError(
            f"{spec.out} was evaluated with other settings ({', '.join(keys)} differ; see {path}); "
            "resume with the same ones or use another --out"
        )
    merged = {**before, "methods": {**before["methods"], **now["methods"]}}
    if merged != before:
        path.write_text(json.dumps(merged, indent=1) + "\n")


def _upgrade_settings(before: dict[str, Any], out: Path) -> dict[str, Any]:
    """Settings of the first format (every method's block inside ``config``) in today's: the blocks of the
    methods that have results become that method's settings."""
    if "methods" in before:
        return before
    config = dict(before["config"])
    blocks = config.pop("methods", {})
    ran = {r["method"] for r in read_results(out / RESULTS_FILE)} if (out / RESULTS_FILE).is_file() else set()
    return {**before, "config": config, "methods": {m: b for m, b in blocks.items() if m in ran}}


def read_runs(out: Path) -> list[dict[str, Any]]:
    """The invocations recorded in ``out/runs.jsonl`` (a line cut off by a kill is skipped)."""
    path = out / RUNS_FILE
    runs = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                runs.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return runs
