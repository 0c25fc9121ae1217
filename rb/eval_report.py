"""The files ``rb eval`` writes from its records: ``report.md``, a summary JSON per gripper and ``failures.csv``.

It renders the results tables (:mod:`rb.eval_tables`) as Markdown and JSON and links the plots
(:mod:`rb.eval_plots`); :func:`write_report` writes them all. No MuJoCo, no JAX.
"""

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rb.eval_plots import write_plots
from rb.eval_records import DIRECT, NO_STAGE, grippers
from rb.eval_tables import (
    PAPER,
    PAPER_DIRECT_RATE,
    PAPER_N_ALL,
    PAPER_N_COMMON,
    PAPER_N_KEPT,
    PAPER_NAMES,
    ClassSuccess,
    DirectSummary,
    MethodRow,
    RestSummary,
    ablation_tables,
    class_success,
    direct_summary,
    main_methods,
    method_table,
    rest_summary,
)
from rbcore.errors import ConfigError


def _round(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)


def _row_json(row: MethodRow, classes: Sequence[ClassSuccess], rest: Sequence[RestSummary]) -> dict[str, Any]:
    """One method's entry of the summary JSON."""
    out: dict[str, Any] = {
        "n_tasks": row.n_tasks,
        "n_seeds": row.n_seeds,
        **{k: _round(getattr(row, k), 2) for k in ("reorient", "place", "overall", "overall_std")},
        **{k: _round(getattr(row, k), 2) for k in ("overall_min", "overall_max")},
        **{k: _round(getattr(row, k), 3) for k in ("planning_s", "execution_s", "trajectory_rad")},
        "n_common": row.n_common,
        **{k: _round(getattr(row, k), 3) for k in ("task_planning_s", "task_execution_s", "task_trajectory_rad")},
        "robot_contact_tasks": row.robot_contact_tasks,
        "failure_stages": dict(row.failure_stages),
        "classes": {c.target_class: {"success": c.successes, "n": c.n} for c in classes if c.method == row.method},
    }
    for r in rest:
        if r.method == row.method:
            out["rest"] = {
                "n": r.n,
                "same_face": _round(r.same_face, 2),
                "median_position_error_m": _round(r.median_position_error_m, 4),
                "median_tilt_deg": _round(r.median_tilt_deg, 2),
                "same_face_from_release": _round(r.same_face_from_release, 2),
                "median_release_offset_m": _round(r.median_release_offset_m, 4),
            }
    return out


def summary_json(
    records: Sequence[dict[str, Any]], gripper: str, variants: Mapping[str, str] | None = None
) -> dict[str, Any]:
    """The summary committed as ``docs/eval/<gripper>.json``.

    Rates are percentages rounded to 2 decimals; times (s) and lengths (rad) are rounded to 3 decimals; absent
    medians are null. ``paper`` holds the paper's rows for the methods that have one. ``methods`` holds the main
    table (every method but the ablation ``variants``, name -> base), ``ablations`` each base with its variants.

    Raises:
      ConfigError: No records of ``gripper``.
    """
    variants = variants or {}
    d = direct_summary(records, gripper)
    rows = method_table(records, gripper, main_methods(records, gripper, variants))
    classes = class_success(records, gripper)
    rest = rest_summary(records, gripper)
    methods = {row.method: _row_json(row, classes, rest) for row in rows}
    ablations = {
        base: {row.method: _row_json(row, (), ()) for row in table}
        for base, table in ablation_tables(records, gripper, variants).items()
    }
    paper = {m: asdict(p) for (g, m), p in PAPER.items() if g == gripper}
    return {
        "gripper": gripper,
        "direct": {
            "n_tasks": d.n_tasks,
            "planned": d.planned,
            "rate": _round(d.rate, 2),
            "kept": d.kept,
            "stages": dict(d.stages),
        },
        "methods": methods,
        "ablations": ablations,
        "paper": {
            "n_tasks": PAPER_N_KEPT,
            "n_all": PAPER_N_ALL,
            "direct_rate": PAPER_DIRECT_RATE,
            "n_common": PAPER_N_COMMON,
            "methods": paper,
        },
    }


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(rows: Sequence[MethodRow], gripper: str) -> str:
    """The paper's table as Markdown; each of our methods with a paper row is followed by it, marked "(paper)".

    Overall % carries ``± std [min, max]`` over run seeds where a method ran more than one seed. A note below the
    table gives the task, seed and common-pair counts.
    """
    lines = [
        "| method | reorient % | place % | overall % | planning s | execution s | trajectory rad |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        overall = _fmt(r.overall)
        if r.overall_std is not None:
            overall += f" ± {r.overall_std:.1f} [{r.overall_min:.1f}, {r.overall_max:.1f}]"
        times = (_fmt(r.planning_s), _fmt(r.execution_s), _fmt(r.trajectory_rad))
        lines.append(f"| {r.method} | {_fmt(r.reorient)} | {_fmt(r.place)} | {overall} | {' | '.join(times)} |")
        p = PAPER.get((gripper, r.method))
        if p is not None:
            cells = (p.reorient, p.place, p.overall, p.planning_s, p.execution_s, p.trajectory_rad)
            lines.append(f"| {PAPER_NAMES[r.method]} (paper) | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
    if rows:
        counts = ", ".join(f"{r.method} {r.n_tasks} tasks x {r.n_seeds} seed{'s' * (r.n_seeds > 1)}" for r in rows)
        lines += [
            "",
            f"Ours: {counts}; timing columns: medians over the {rows[0].n_common} (task, seed) pairs every method "
            f"solved. Paper: {PAPER_N_KEPT} tasks, timing over the {PAPER_N_COMMON} tasks both methods solved.",
        ]
    return "\n".join(lines) + "\n"


def _rest_table(rows: Sequence[RestSummary]) -> str:
    """Labels vs execution, one row per method."""
    lines = [
        "| method | reorientations compared | same face % | median position error (cm) | median tilt (deg) "
        "| same face % from the actual release | median release offset (cm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        offset = None if r.median_release_offset_m is None else 100 * r.median_release_offset_m
        lines.append(
            f"| {r.method} | {r.n} | {r.same_face:.1f} | {100 * r.median_position_error_m:.1f} | "
            f"{r.median_tilt_deg:.1f} | {_fmt(r.same_face_from_release)} | {_fmt(offset)} |"
        )
    return "\n".join(lines) + "\n"


FAILURES_FILE = "failures.csv"
FAILURE_COLUMNS = ("gripper", "method", "run_seed", "task", "target_class", "failure_stage", "failure")


def write_failures(records: Sequence[dict[str, Any]], path: str | Path) -> int:
    """Writes every failed method record (not the direct filter's) as one CSV row of :data:`FAILURE_COLUMNS`,
    sorted by gripper, method, run seed and task; returns the number of rows."""
    import csv

    failed = sorted(
        (r for r in records if r["method"] != DIRECT and not r["success"]),
        key=lambda r: (r["gripper"], r["method"], r["run_seed"], r["task"]),
    )
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FAILURE_COLUMNS)
        for r in failed:
            row = {**r, "failure_stage": r["failure_stage"] or NO_STAGE}
            w.writerow([row.get(k, "") for k in FAILURE_COLUMNS])
    return len(failed)


def _failure_table(d: DirectSummary, rows: Sequence[MethodRow]) -> str:
    """Failure-stage counts: one row per stage, one column for the direct filter and one per method."""
    columns = {f"{DIRECT} (unplanned)": dict(d.stages)} | {r.method: dict(r.failure_stages) for r in rows}
    stages = sorted({s for c in columns.values() for s in c})
    lines = ["| stage | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    lines += [f"| {s} | " + " | ".join(str(c.get(s, 0)) for c in columns.values()) + " |" for s in stages]
    return "\n".join(lines) + "\n"


def _class_table(cs: Sequence[ClassSuccess]) -> str:
    """Success % (successes / records) per target class and method."""
    methods = sorted({c.method for c in cs})
    cells = {(c.method, c.target_class): f"{c.percent:.1f} ({c.successes}/{c.n})" for c in cs}
    lines = ["| target class | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for cls in sorted({c.target_class for c in cs}):
        lines.append(f"| {cls} | " + " | ".join(cells.get((m, cls), "-") for m in methods) + " |")
    return "\n".join(lines) + "\n"


def write_report(
    records: Sequence[dict[str, Any]],
    out_dir: str | Path,
    meta: dict[str, Any],
    variants: Mapping[str, str] | None = None,
) -> Path:
    """Writes ``report.md``, ``<gripper>.json`` per gripper present (:func:`summary_json`), ``failures.csv``
    (:func:`write_failures`) and the plots.

    Args:
      records: Records of one evaluation (any grippers).
      out_dir: Output folder, created if needed; plots are linked relative to it.
      meta: What to record about the run (command, date, machine, wall time, ...), rendered as a list in order.
      variants: Ablation variant -> base method (``rb.reorient_methods.VARIANTS``): tabulated apart, as ablations.

    Returns:
      The path of ``report.md``.

    Raises:
      ConfigError: ``records`` is empty.
    """
    if not records:
        raise ConfigError("no eval records to report")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plots = write_plots([r for r in records if r["method"] not in (variants or {})], out_dir)  # the main methods
    n_failed = write_failures(records, out_dir / FAILURES_FILE)
    parts = ["# Evaluation report\n", "\n".join(f"- **{k}**: {v}" for k, v in meta.items()) + "\n"]
    parts.append(f"Every failed run and the stage that failed: [{FAILURES_FILE}]({FAILURES_FILE}) ({n_failed} rows).\n")
    for g in grippers(records):
        (out_dir / f"{g}.json").write_text(json.dumps(summary_json(records, g, variants), indent=2) + "\n")
        d = direct_summary(records, g)
        rows = method_table(records, g, main_methods(records, g, variants or {}))
        parts += [
            f"## {g}\n",
            f"Direct pick-and-place planned {d.planned} of {d.n_tasks} tasks ({_fmt(d.rate)} %; paper "
            f"~{PAPER_DIRECT_RATE:.0f} %); {d.kept} kept (paper: {PAPER_N_KEPT} of {PAPER_N_ALL}). "
            f"Summary: [{g}.json]({g}.json).\n",
            "### Results\n",
            markdown_table(rows, g),
            "### Failure stages\n",
            _failure_table(d, rows),
            "### Success per target class\n",
            _class_table(class_success(records, g)),
        ]
        for base, table in ablation_tables(records, g, variants or {}).items():
            parts += [f"### Ablations of {base}\n", markdown_table(table, g)]
        rest = rest_summary(records, g)
        if rest:
            parts += [
                "### Labels vs execution\n",
                "Where each executed reorientation came to rest, against the drop simulation that labels its "
                "release (`sim.drops.rest_agreement`; goal: >= 95 % on the same face, median position error < 1 cm).\n",
                _rest_table(rest),
            ]
    parts += ["## Plots\n", "\n\n".join(f"![{p.stem}]({p.name})" for p in plots) + "\n"]
    path = out_dir / "report.md"
    path.write_text("\n".join(parts))
    return path
