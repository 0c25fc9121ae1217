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

Every (task, gripper, method, run seed) is one unit of work, run in a process pool or on a Ray cluster
(:mod:`rb.executors`, ``--executor``); this process reads the piles and sends them to the workers, and appends each
finished unit to ``results.jsonl`` as one JSON line, so a killed run (even ``kill -9``) resumes where it stopped: a
rerun of the same command skips the units already there (a line cut off by the kill is dropped first). The settings
the results depend on (layout, pipeline config, pile source, and each method's own config block) are kept in
``settings.json``; resuming with other settings is an error, while a method new to the folder adds its block, so
methods can be evaluated one after another on the same kept tasks. A unit that raises is recorded with
``failure_stage = "error"`` and its message instead of stopping the run. ``--videos failed`` writes the videos of
this invocation's failed units to ``videos/`` (:mod:`rb.eval_units`); they are an output, not a setting.
At the end the tables in the paper's format, plots and a Markdown report are written (:mod:`rb.eval_report`), over
the units of this invocation.

This module is the run loop: it builds the task set, runs the units in a process pool and records each invocation.
The tasks and their piles are in :mod:`rb.eval_tasks`, a unit's run and record in :mod:`rb.eval_units`, the spec and
the settings a resume must match in :mod:`rb.eval_settings`.
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from rb.eval_records import DIRECT
from rb.eval_settings import EvalSpec, check_settings, validate
from rb.eval_tasks import FIRST_EVAL_PILE, EvalTask, describe_task_seeds, existing_pile, save_own_pile, task_worker
from rb.eval_units import (
    RESULTS_FILE,
    VIDEOS_DIR,
    Unit,
    error_record,
    init_worker,
    read_results,
    unit_worker,
    video_name,
)
from rb.executors import Executor, LocalExecutor
from rb.video import Clip
from rbcore import folder_lock
from rbcore.errors import ConfigError

TASKS_FILE = "tasks.json"
RUNS_FILE = "runs.jsonl"  # one line per invocation: command, date, machine, wall time, units run
DIRECT_SEED = 0  # the direct filter's run seed, whatever --seed is, so that every run keeps the same tasks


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
        pile_dir, own_dir = _pile_dirs(spec)
        args = [(s, existing_pile(FIRST_EVAL_PILE + s, pile_dir, own_dir)) for s in todo]
        bar = tqdm(total=len(todo), desc="task set", disable=not progress, unit="pile")
        for row, simulated in _pool_map(executor(spec), task_worker, args):
            if simulated is not None:
                save_own_pile(simulated, own_dir)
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


def executor(spec: EvalSpec) -> Executor:
    """Where the spec's units run: its executor, else a process pool of ``spec.workers``."""
    return spec.executor or LocalExecutor(spec.workers)


def _pile_dirs(spec: EvalSpec) -> tuple[str | None, str]:
    """The pile folder given (or None) and the folder of the piles simulated for this evaluation."""
    return (str(spec.pile_dir) if spec.pile_dir is not None else None), str(spec.out / "piles")


def _pool_map(ex: Executor, fn, items: Sequence[tuple], initializer=None, initargs=()) -> Iterable:
    """Results of ``fn(*item)`` over items as they finish (in this process for a local executor of one worker)."""
    if isinstance(ex, LocalExecutor) and (ex.workers <= 1 or len(items) <= 1):
        if initializer is not None:
            initializer(*initargs)
        for it in items:
            yield fn(*it)
        return
    with ex.pool(initializer, initargs) as pool:
        yield from pool.as_completed(fn, items)


def _unit_args(spec: EvalSpec, todo: list[Unit]) -> tuple[list[tuple[Unit, Any]], list[dict[str, Any]]]:
    """(unit, pile) for the units whose pile reads, and the error records of those whose pile does not."""
    piles: dict[int, Any] = {}
    pile_dir, own_dir = _pile_dirs(spec)
    args, errors = [], []
    for u in todo:
        seed = u.task.pile_seed
        if seed not in piles:
            try:
                piles[seed] = existing_pile(seed, pile_dir, own_dir)
            except Exception as e:  # recorded per unit, as a unit that raises is
                piles[seed] = f"{type(e).__name__}: {e}"
        p = piles[seed]
        if p is None or isinstance(p, str):
            errors.append(error_record(u, p or f"pile {seed} is missing from {own_dir}", 0.0))
        else:
            args.append((u, p))
    return args, errors


def _run_units(spec: EvalSpec, units: list[Unit], done: dict, desc: str, progress: bool) -> int:
    """Runs the units not yet in ``done``, appending each record to the results file as it finishes.

    Returns:
      The number of units run.
    """
    todo = [u for u in units if u.key not in done]
    if not todo:
        return 0
    path = spec.out / RESULTS_FILE
    initargs = (spec.config.to_json(), spec.layout, spec.videos)
    args, errors = _unit_args(spec, todo)
    ok = n = 0
    for u in units:
        rec = done.get(u.key)
        if rec is not None:
            n += 1
            ok += rec["direct_planned"] if u.method == DIRECT else rec["success"]
    bar = tqdm(total=len(units), initial=len(units) - len(todo), desc=desc, disable=not progress, unit="task")
    label = "planned" if units[0].method == DIRECT else "success"
    notes: set[str] = set()
    with open(path, "a") as f:
        outputs = _pool_map(executor(spec), unit_worker, args, init_worker, initargs)
        for rec, clip in itertools.chain(((e, None) for e in errors), outputs):
            if clip is not None:  # before its record: a run killed in between redoes the unit and its video
                _save_clip(spec.out, rec, clip, notes)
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


def _save_clip(out: Path, record: dict[str, Any], clip: Clip, notes: set[str]) -> None:
    """Writes a unit's video to ``out/videos/``; a note (why none was made, or that it is a GIF) goes to stderr
    once per run of units."""
    if clip.data:
        folder = out / VIDEOS_DIR
        folder.mkdir(parents=True, exist_ok=True)
        (folder / (video_name(record) + clip.suffix)).write_bytes(clip.data)
    if clip.note and clip.note not in notes:
        notes.add(clip.note)
        tqdm.write(f"note: {video_name(record)}: {clip.note}", file=sys.stderr)


def evaluate(spec: EvalSpec, progress: bool = True, report: bool = True) -> dict[str, Any]:
    """Runs the evaluation (resuming what ``spec.out`` already holds); returns the run's summary.

    Returns:
      ``{"tasks": n, "kept": {gripper: n}, "wall_s": s, "report": path or None}``, and with videos asked for
      ``"videos"``: the files in ``out/videos/``.
    """
    validate(spec)
    # One run per folder: a second one would run the units the first has not written yet again, and both would
    # append their records.
    with folder_lock.locked(spec.out, "`rb eval` run"):
        return _evaluate(spec, progress, report)


def _evaluate(spec: EvalSpec, progress: bool, report: bool) -> dict[str, Any]:
    t0 = time.perf_counter()  # the folder exists: the lock made it
    check_settings(spec)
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
        "machine": _machine(spec),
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
        tasks_line = f"task seeds {describe_task_seeds(spec.tasks)} x 3 faces = {len(tasks)} tasks"
        report_path = _write_report(spec.out, records, {"tasks": tasks_line, "run seeds": seeds})
    summary = {"tasks": len(tasks), "kept": kept, "wall_s": round(wall, 1), "report": str(report_path or "")}
    if spec.videos != "none":
        summary["videos"] = len(list((spec.out / VIDEOS_DIR).glob("*"))) if (spec.out / VIDEOS_DIR).is_dir() else 0
    return summary


def _machine(spec: EvalSpec) -> str:
    """The machine line of ``runs.jsonl``: this one's cores and the workers (and the Ray cluster's CPUs)."""
    here = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    ex = executor(spec)
    if isinstance(ex, LocalExecutor):
        return f"{here}, {ex.workers} workers"
    return f"{here}, {ex.name} cluster of {ex.workers} CPUs"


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
