"""The records of ``rb eval`` as its report reads them: their fields, the JSONL reader and the per-gripper selection.

Every table, plot and file of the report starts from these; they live apart so that each of those modules checks and
groups the records the same way. Standard library only: no MuJoCo, no JAX.

A record is one JSON object per (task, method, run seed), as ``rb eval`` writes it (:data:`METHOD_FIELDS`).
``method == "direct"`` marks the direct pick-and-place filter record of a task (:data:`DIRECT_FIELDS`); every other
method name is a reorientation method evaluated on the kept tasks (those direct pick-and-place failed to plan).
Method records are taken as given: nothing here drops tasks the direct filter planned.
"""

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rbcore.errors import ConfigError, RbError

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


def of_gripper(records: Sequence[dict[str, Any]], gripper: str) -> list[dict[str, Any]]:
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


def method_runs(records: Sequence[dict[str, Any]]) -> dict[str, dict[tuple[str, int], dict[str, Any]]]:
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


def grippers(records: Sequence[dict[str, Any]]) -> list[str]:
    """The grippers present in ``records``, sorted; RbError if a record names none."""
    for i, r in enumerate(records):
        if "gripper" not in r:
            raise RbError(f"record {i} (task {r.get('task')!r}, method {r.get('method')!r}) lacks gripper")
    return sorted({r["gripper"] for r in records})
