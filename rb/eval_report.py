"""The results tables of ``rb eval``: its JSONL records to the paper's table, a summary JSON, plots and a report.

numpy only (matplotlib, Agg backend, is imported inside :func:`write_plots`); no MuJoCo, no JAX.

A record is one JSON object per (task, method, run seed), as ``rb eval`` writes it (:data:`METHOD_FIELDS`).
``method == "direct"`` marks the direct pick-and-place filter record of a task (:data:`DIRECT_FIELDS`); every other
method name is a reorientation method evaluated on the kept tasks (those direct pick-and-place failed to plan).
Method records are taken as given: this module does not drop tasks the direct filter planned.

Rates are percentages (0-100) everywhere: in :class:`MethodRow`, :class:`DirectSummary`, the summary JSON and the
tables, as the paper prints them. Conventions of the original evaluation:

- reorient %: tasks with a reorientation executed / tasks;
- place %: successes among the reoriented tasks / reoriented tasks;
- overall %: successes / tasks;
- each is computed per run seed and averaged over seeds; overall's spread over seeds is given as its sample standard
  deviation (ddof 1) and its min / max;
- the planning / execution / trajectory medians (reorientation search and carry only) are taken over the
  (task, run seed) pairs that EVERY compared method solved, as the paper's timing columns cover only the tasks
  both methods solved; the whole-task medians are over each method's own successes.
"""

import json
import statistics
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rbcore.errors import ConfigError, RbError, unknown

DIRECT = "direct"
"""The ``method`` of a direct pick-and-place filter record."""

DIRECT_FIELDS = ("task", "target_class", "gripper", "method", "run_seed", "direct_planned", "failure_stage")
"""Fields a direct record must hold."""

METHOD_FIELDS = (
    *DIRECT_FIELDS,
    "reoriented",
    "success",
    "planning_s",
    "execution_s",
    "trajectory_rad",
    "task_planning_s",
    "task_execution_s",
    "task_trajectory_rad",
    "robot_contacts",
)
"""Fields a method record must hold (the three reorientation figures may be null)."""

NO_STAGE = "(none)"
"""Stage name counted for a failed record whose ``failure_stage`` is empty."""


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's simulation table (146 kept tasks); rates in percent, medians in s / rad."""

    reorient: float
    place: float
    overall: float
    planning_s: float
    execution_s: float
    trajectory_rad: float


PAPER: dict[tuple[str, str], PaperRow] = {
    ("i_shape", "heuristic"): PaperRow(71.9, 81.0, 58.2, 3.3, 4.0, 4.2),
    ("i_shape", "reorientbot"): PaperRow(97.9, 95.1, 93.2, 2.5, 3.2, 3.3),
    ("l_shape", "heuristic"): PaperRow(74.0, 58.3, 43.2, 3.0, 3.6, 3.6),
    ("l_shape", "reorientbot"): PaperRow(91.1, 85.7, 78.1, 2.0, 2.8, 2.7),
}
"""The paper's results, keyed by (gripper, our method name); other methods have no paper row."""

PAPER_N_ALL = 600
PAPER_N_KEPT = 146
PAPER_N_COMMON = 38
PAPER_DIRECT_RATE = round(100.0 * (PAPER_N_ALL - PAPER_N_KEPT) / PAPER_N_ALL, 1)
"""Direct pick-and-place planned for 454 of 600 tasks (~76 %)."""

PAPER_NAMES = {"heuristic": "heuristic", "reorientbot": "ReorientBot"}


@dataclass(frozen=True)
class MethodRow:
    """One method's results on one gripper.

    Attributes:
      method: Method name.
      gripper: Gripper name.
      n_tasks: Distinct tasks with a record of this method.
      n_seeds: Distinct run seeds.
      reorient: Reorientation executed, % of tasks (mean over seeds).
      place: Success given a reorientation, % (mean over the seeds that reoriented at all; None if none did).
      overall: Success, % of tasks (mean over seeds).
      overall_std: Sample standard deviation of overall % over seeds (None for one seed).
      overall_min: Lowest overall % of a seed.
      overall_max: Highest overall % of a seed.
      planning_s: Median reorientation planning time (s) over the common pairs (None if there are none).
      execution_s: Median reorientation execution time (s) over the common pairs.
      trajectory_rad: Median reorientation trajectory length (rad) over the common pairs.
      n_common: (task, run seed) pairs every compared method solved.
      task_planning_s: Median whole-task planning time (s) over this method's successes.
      task_execution_s: Median whole-task execution time (s) over this method's successes.
      task_trajectory_rad: Median whole-task trajectory length (rad) over this method's successes.
      robot_contact_tasks: Records (task, seed) with an arm contact beyond the suction contact.
      failure_stages: (stage, count) over the failed records, most frequent first.
    """

    method: str
    gripper: str
    n_tasks: int
    n_seeds: int
    reorient: float
    place: float | None
    overall: float
    overall_std: float | None
    overall_min: float
    overall_max: float
    planning_s: float | None
    execution_s: float | None
    trajectory_rad: float | None
    n_common: int
    task_planning_s: float | None
    task_execution_s: float | None
    task_trajectory_rad: float | None
    robot_contact_tasks: int
    failure_stages: tuple[tuple[str, int], ...]


@dataclass(frozen=True)
class DirectSummary:
    """The direct pick-and-place filter on one gripper.

    Attributes:
      gripper: Gripper name.
      n_tasks: Tasks with a direct record.
      planned: Tasks direct pick-and-place planned.
      rate: ``planned`` as % of ``n_tasks`` (None without tasks).
      kept: Tasks it failed to plan (kept for the reorientation methods).
      stages: (failure stage, count) over the kept tasks, most frequent first.
    """

    gripper: str
    n_tasks: int
    planned: int
    rate: float | None
    kept: int
    stages: tuple[tuple[str, int], ...]


@dataclass(frozen=True)
class ClassSuccess:
    """Successes of one method on the tasks of one target class (pooled over run seeds)."""

    method: str
    target_class: str
    successes: int
    n: int

    @property
    def percent(self) -> float:
        """Successes as % of the records."""
        return 100.0 * self.successes / self.n


def load_records(path: str | Path) -> list[dict[str, Any]]:
    """Reads an ``rb eval`` JSONL file.

    A last line that does not parse is taken for a record cut off by a killed run: it is skipped with a warning.

    Args:
      path: The JSONL file; blank lines are ignored.

    Returns:
      The records in file order.

    Raises:
      RbError: The file is missing, or a line other than the last is not a JSON object.
    """
    path = Path(path)
    if not path.is_file():
        raise RbError(f"no eval records at {path}")
    lines = [(i, line) for i, line in enumerate(path.read_text().splitlines(), start=1) if line.strip()]
    records = []
    for k, (i, line) in enumerate(lines):
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            if k == len(lines) - 1:
                warnings.warn(f"{path}:{i}: skipping a truncated last record ({e.msg})", stacklevel=2)
                break
            raise RbError(f"{path}:{i}: corrupt record ({e.msg}); only the last line may be truncated") from e
        if not isinstance(record, dict):
            raise RbError(f"{path}:{i}: a record must be a JSON object, got {type(record).__name__}")
        records.append(record)
    return records


def _of_gripper(records: Sequence[dict[str, Any]], gripper: str) -> list[dict[str, Any]]:
    """The records of one gripper, checked; ConfigError naming the grippers present if it has none."""
    selected = []
    for i, r in enumerate(records):
        fields = DIRECT_FIELDS if r.get("method") == DIRECT else METHOD_FIELDS
        missing = [f for f in fields if f not in r]
        if missing:
            raise RbError(f"record {i} (task {r.get('task')!r}, method {r.get('method')!r}) lacks {', '.join(missing)}")
        if r["gripper"] == gripper:
            selected.append(r)
    if not selected:
        present = ", ".join(grippers(records)) or "none"
        raise ConfigError(f"no eval records of gripper {gripper!r}; grippers present: {present}")
    return selected


def _median(values: Iterable[float | None]) -> float | None:
    """Median of the non-null values; None if there are none."""
    present = [float(v) for v in values if v is not None]
    return statistics.median(present) if present else None


def _stage_counts(records: Iterable[dict[str, Any]]) -> tuple[tuple[str, int], ...]:
    """(stage, count), most frequent first, then by name."""
    counts = Counter(r["failure_stage"] or NO_STAGE for r in records)
    return tuple(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def _by_method(records: Sequence[dict[str, Any]]) -> dict[str, dict[tuple[str, int], dict[str, Any]]]:
    """Method records by method, then (task, run seed); RbError on a duplicate."""
    out: dict[str, dict[tuple[str, int], dict[str, Any]]] = {}
    for r in records:
        if r["method"] == DIRECT:
            continue
        runs = out.setdefault(r["method"], {})
        key = (r["task"], r["run_seed"])
        if key in runs:
            raise RbError(f"two records of method {r['method']!r} for task {key[0]!r}, run seed {key[1]}")
        runs[key] = r
    return dict(sorted(out.items()))


def method_table(
    records: Sequence[dict[str, Any]], gripper: str, methods: Sequence[str] | None = None
) -> list[MethodRow]:
    """The paper's table for one gripper: one row per reorientation method.

    Args:
      records: Records of any grippers and methods (direct records are ignored here).
      gripper: The gripper to tabulate.
      methods: The methods compared, in row order; they define the common (task, seed) pairs of the timing
        medians (those every one of them solved). Default: every method with records, sorted by name.

    Returns:
      One :class:`MethodRow` per method (empty if the gripper has only direct records).

    Raises:
      ConfigError: No records of ``gripper``, or an unknown method in ``methods``.
      RbError: A record lacks a field, or a (task, method, run seed) appears twice.
    """
    by_method = _by_method(_of_gripper(records, gripper))
    if methods is None:
        methods = list(by_method)
    for m in methods:
        if m not in by_method:
            raise ConfigError(unknown(f"method for gripper {gripper!r}", m, by_method))
    compared = [by_method[m] for m in methods]
    solved = [{k for k, r in runs.items() if r["success"]} for runs in compared]
    common = set.intersection(*solved) if solved else set()
    return [_row(m, gripper, runs, common) for m, runs in zip(methods, compared, strict=True)]


def _row(
    method: str, gripper: str, runs: dict[tuple[str, int], dict[str, Any]], common: set[tuple[str, int]]
) -> MethodRow:
    """One method's row from its records keyed by (task, run seed)."""
    seeds = sorted({seed for _, seed in runs})
    reorient, place, overall = [], [], []
    for seed in seeds:
        rs = [r for (_, s), r in runs.items() if s == seed]
        reoriented = [r for r in rs if r["reoriented"]]
        reorient.append(100.0 * len(reoriented) / len(rs))
        overall.append(100.0 * sum(bool(r["success"]) for r in rs) / len(rs))
        if reoriented:
            place.append(100.0 * sum(bool(r["success"]) for r in reoriented) / len(reoriented))
    solved = [r for r in runs.values() if r["success"]]
    shared = [r for k, r in runs.items() if k in common]
    return MethodRow(
        method=method,
        gripper=gripper,
        n_tasks=len({task for task, _ in runs}),
        n_seeds=len(seeds),
        reorient=float(np.mean(reorient)),
        place=float(np.mean(place)) if place else None,
        overall=float(np.mean(overall)),
        overall_std=float(np.std(overall, ddof=1)) if len(overall) > 1 else None,
        overall_min=min(overall),
        overall_max=max(overall),
        planning_s=_median(r["planning_s"] for r in shared),
        execution_s=_median(r["execution_s"] for r in shared),
        trajectory_rad=_median(r["trajectory_rad"] for r in shared),
        n_common=len(shared),
        task_planning_s=_median(r["task_planning_s"] for r in solved),
        task_execution_s=_median(r["task_execution_s"] for r in solved),
        task_trajectory_rad=_median(r["task_trajectory_rad"] for r in solved),
        robot_contact_tasks=sum(r["robot_contacts"] > 0 for r in runs.values()),
        failure_stages=_stage_counts(r for r in runs.values() if not r["success"]),
    )


def direct_summary(records: Sequence[dict[str, Any]], gripper: str) -> DirectSummary:
    """The direct pick-and-place filter on one gripper, over its distinct tasks.

    A task with several direct records (e.g. one per run seed) counts once; they must agree on ``direct_planned``.

    Raises:
      ConfigError: No records of ``gripper``.
      RbError: A record lacks a field, or the direct records of one task disagree.
    """
    by_task: dict[str, dict[str, Any]] = {}
    for r in _of_gripper(records, gripper):
        if r["method"] != DIRECT:
            continue
        seen = by_task.setdefault(r["task"], r)
        if bool(seen["direct_planned"]) != bool(r["direct_planned"]):
            raise RbError(f"direct records of task {r['task']!r} ({gripper}) disagree on direct_planned")
    planned = sum(bool(r["direct_planned"]) for r in by_task.values())
    n = len(by_task)
    return DirectSummary(
        gripper=gripper,
        n_tasks=n,
        planned=planned,
        rate=100.0 * planned / n if n else None,
        kept=n - planned,
        stages=_stage_counts(r for r in by_task.values() if not r["direct_planned"]),
    )


def class_success(records: Sequence[dict[str, Any]], gripper: str) -> list[ClassSuccess]:
    """Success per (method, target class) on one gripper, pooled over run seeds, sorted by method then class."""
    counts: Counter[tuple[str, str]] = Counter()
    wins: Counter[tuple[str, str]] = Counter()
    for method, runs in _by_method(_of_gripper(records, gripper)).items():
        for r in runs.values():
            counts[method, r["target_class"]] += 1
            wins[method, r["target_class"]] += bool(r["success"])
    return [ClassSuccess(m, c, wins[m, c], n) for (m, c), n in sorted(counts.items())]


def grippers(records: Sequence[dict[str, Any]]) -> list[str]:
    """The grippers present in ``records``, sorted; RbError if a record names none."""
    for i, r in enumerate(records):
        if "gripper" not in r:
            raise RbError(f"record {i} (task {r.get('task')!r}, method {r.get('method')!r}) lacks gripper")
    return sorted({r["gripper"] for r in records})


def _round(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)


@dataclass(frozen=True)
class RestSummary:
    """Labels against execution for one method: executed reorientations whose rest pose was compared with the drop
    that labels their release (records without the comparison, from older runs, are left out).

    Attributes:
      method: Method name.
      n: Compared reorientations.
      same_face: % resting on the predicted face.
      median_position_error_m: Median horizontal distance between predicted and actual rest (m).
      median_tilt_deg: Median angle between the predicted and actual up direction (deg).
      same_face_from_release: % whose drop from the object's pose at release (not the planned one) rests on the
        actual face (None for records without it).
      median_release_offset_m: Median distance between the planned and the actual release pose (m; None likewise).
    """

    method: str
    n: int
    same_face: float
    median_position_error_m: float
    median_tilt_deg: float
    same_face_from_release: float | None = None
    median_release_offset_m: float | None = None


def rest_summary(records: Sequence[dict[str, Any]], gripper: str) -> list[RestSummary]:
    """:class:`RestSummary` per method of a gripper (methods without any compared reorientation are left out)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in _of_gripper(records, gripper):
        if r["method"] != DIRECT and r.get("rest_same_face") is not None:
            by.setdefault(r["method"], []).append(r)
    return [
        RestSummary(
            method=m,
            n=len(rs),
            same_face=100.0 * sum(bool(r["rest_same_face"]) for r in rs) / len(rs),
            median_position_error_m=float(np.median([r["rest_position_error_m"] for r in rs])),
            median_tilt_deg=float(np.median([r["rest_tilt_deg"] for r in rs])),
            same_face_from_release=_percent([r.get("rest_same_face_from_release") for r in rs]),
            median_release_offset_m=_median(r.get("release_offset_m") for r in rs),
        )
        for m, rs in sorted(by.items())
    ]


def _percent(flags: Sequence[bool | None]) -> float | None:
    """% True among the flags that are not None (None if all are)."""
    known = [bool(f) for f in flags if f is not None]
    return 100.0 * sum(known) / len(known) if known else None


def main_methods(records: Sequence[dict[str, Any]], gripper: str, variants: Mapping[str, str]) -> list[str]:
    """The methods of a gripper's main table: every method with records but the ablation variants."""
    return [m for m in _by_method(_of_gripper(records, gripper)) if m not in variants]


def ablation_tables(
    records: Sequence[dict[str, Any]], gripper: str, variants: Mapping[str, str]
) -> dict[str, list[MethodRow]]:
    """Per base method with evaluated variants: the table of the base and its variants, on the (task, run seed)
    pairs all of them ran (variants may run fewer seeds than the main evaluation).

    Args:
      records: Records of any grippers and methods.
      gripper: The gripper to tabulate.
      variants: Variant name -> base method name (``rb.reorient_methods.VARIANTS``).
    """
    by_method = _by_method(_of_gripper(records, gripper))
    out: dict[str, list[MethodRow]] = {}
    for base in sorted({b for v, b in variants.items() if v in by_method and b in by_method}):
        group = [base, *sorted(v for v, b in variants.items() if b == base and v in by_method)]
        keys = set.intersection(*(set(by_method[m]) for m in group))
        if keys:
            subset = [r for m in group for k, r in by_method[m].items() if k in keys]
            out[base] = method_table(subset, gripper, group)
    return out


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


def write_plots(records: Sequence[dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """Writes the evaluation plots as PNG files in ``out_dir``, one panel per gripper present.

    Files: ``success.png`` (overall % per method, ± std over seeds, paper values as markers),
    ``planning_time.png`` and ``trajectory_length.png`` (box plots over all reoriented records),
    ``class_success.png`` (success % per target class and method), ``failure_stages.png`` (failure-stage counts per
    method and of the direct filter).

    Returns:
      The paths written, in the order above.

    Raises:
      ConfigError: ``records`` is empty.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not records:
        raise ConfigError("no eval records to plot")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    gs = grippers(records)
    tables = {g: method_table(records, g) for g in gs}
    paths = []

    def panels(name: str, title: str, width: float = 5.0):
        fig, axes = plt.subplots(1, len(gs), figsize=(width * len(gs), 4), squeeze=False)
        fig.suptitle(title)
        paths.append(out_dir / name)
        return fig, axes[0]

    def save(fig) -> None:
        fig.tight_layout()
        fig.savefig(paths[-1], dpi=80)
        plt.close(fig)

    fig, axes = panels("success.png", "Overall success (kept tasks)")
    for ax, g in zip(axes, gs, strict=True):
        rows = tables[g]
        x = np.arange(len(rows))
        err = [r.overall_std or 0.0 for r in rows]
        ax.bar(x, [r.overall for r in rows], yerr=err, capsize=4, label="ours (mean ± std over seeds)")
        marked = [(i, PAPER[g, r.method].overall) for i, r in enumerate(rows) if (g, r.method) in PAPER]
        if marked:
            ax.plot(*zip(*marked, strict=True), "k_", markersize=24, markeredgewidth=2, label="paper")
        ax.set_xticks(x, [r.method for r in rows], rotation=20)
        ax.set(title=g, xlabel="method", ylabel="overall success %", ylim=(0, 118), yticks=range(0, 101, 20))
        ax.legend(loc="upper center", ncol=2, fontsize="small")
    save(fig)

    for name, key, label in (
        ("planning_time.png", "planning_s", "reorientation planning time (s)"),
        ("trajectory_length.png", "trajectory_rad", "reorientation trajectory length (rad)"),
    ):
        fig, axes = panels(name, f"{label[0].upper()}{label[1:]}, all reoriented tasks")
        for ax, g in zip(axes, gs, strict=True):
            by_method = _by_method(_of_gripper(records, g))
            data = [
                [r[key] for r in runs.values() if r["reoriented"] and r[key] is not None] for runs in by_method.values()
            ]
            if not data:  # only the direct filter ran
                ax.text(0.5, 0.5, "no method records", ha="center", va="center", transform=ax.transAxes)
            else:
                ax.boxplot(data, tick_labels=list(by_method))
            ax.tick_params(axis="x", labelrotation=20)
            ax.set(title=g, xlabel="method", ylabel=label)
        save(fig)

    fig, axes = panels("class_success.png", "Success per target class", width=7.0)
    for ax, g in zip(axes, gs, strict=True):
        cs = class_success(records, g)
        classes = sorted({c.target_class for c in cs})
        methods = sorted({c.method for c in cs})
        w = 0.8 / max(len(methods), 1)
        for j, m in enumerate(methods):
            pct = {c.target_class: c.percent for c in cs if c.method == m}
            ax.bar(np.arange(len(classes)) + j * w, [pct.get(c, 0.0) for c in classes], w, label=m)
        ax.set_xticks(np.arange(len(classes)) + 0.4 - w / 2, classes, rotation=30, ha="right")
        ax.set(title=g, xlabel="target class", ylabel="success %", ylim=(0, 118), yticks=range(0, 101, 20))
        ax.legend(loc="upper center", ncol=max(len(methods), 1), fontsize="small")
    save(fig)

    fig, axes = panels("failure_stages.png", "Failure stages", width=7.0)
    for ax, g in zip(axes, gs, strict=True):
        counts = {f"{DIRECT} (unplanned)": dict(direct_summary(records, g).stages)}
        counts |= {r.method: dict(r.failure_stages) for r in tables[g]}
        stages = sorted({s for c in counts.values() for s in c})
        w = 0.8 / len(counts)
        for j, (m, c) in enumerate(counts.items()):
            ax.barh(np.arange(len(stages)) + j * w, [c.get(s, 0) for s in stages], w, label=m)
        ax.set_yticks(np.arange(len(stages)) + 0.4 - w / 2, stages)
        ax.set(title=g, xlabel="records", ylabel="failure stage")
        ax.legend(fontsize="small")
    save(fig)
    return paths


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
