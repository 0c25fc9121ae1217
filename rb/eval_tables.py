"""The results tables of ``rb eval``: its records to the paper's table, per method and gripper, and the paper's own.

The rows here are plain data; the report (:mod:`rb.eval_report`) and the plots (:mod:`rb.eval_plots`) render them, so
that both show the same numbers. numpy only; no MuJoCo, no JAX.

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

import statistics
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rb.eval_records import DIRECT, NO_STAGE, method_runs, of_gripper
from rbcore.errors import ConfigError, RbError, unknown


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


def _median(values: Iterable[float | None]) -> float | None:
    """Median of the non-null values; None if there are none."""
    present = [float(v) for v in values if v is not None]
    return statistics.median(present) if present else None


def _stage_counts(records: Iterable[dict[str, Any]]) -> tuple[tuple[str, int], ...]:
    """(stage, count), most frequent first, then by name."""
    counts = Counter(r["failure_stage"] or NO_STAGE for r in records)
    return tuple(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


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
    by_method = method_runs(of_gripper(records, gripper))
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
    for r in of_gripper(records, gripper):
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
    for method, runs in method_runs(of_gripper(records, gripper)).items():
        for r in runs.values():
            counts[method, r["target_class"]] += 1
            wins[method, r["target_class"]] += bool(r["success"])
    return [ClassSuccess(m, c, wins[m, c], n) for (m, c), n in sorted(counts.items())]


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
    for r in of_gripper(records, gripper):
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
    return [m for m in method_runs(of_gripper(records, gripper)) if m not in variants]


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
    by_method = method_runs(of_gripper(records, gripper))
    out: dict[str, list[MethodRow]] = {}
    for base in sorted({b for v, b in variants.items() if v in by_method and b in by_method}):
        group = [base, *sorted(v for v, b in variants.items() if b == base and v in by_method)]
        keys = set.intersection(*(set(by_method[m]) for m in group))
        if keys:
            subset = [r for m in group for k, r in by_method[m].items() if k in keys]
            out[base] = method_table(subset, gripper, group)
    return out
