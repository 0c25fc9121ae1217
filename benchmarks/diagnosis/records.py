"""The failed records of an ``rb eval`` folder, and the pipeline config they ran with, for the diagnosis scripts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ml_collections import ConfigDict


def record_arguments(ap: argparse.ArgumentParser, stage: str, n: int) -> None:
    """The options that choose the records of :func:`failed_records`: ``--eval``, ``--grippers``, ``--method``,
    ``--seed`` and ``--n`` (default ``n``)."""
    from sim.grippers import DEFAULT_GRIPPER

    ap.add_argument("--eval", default="docs/eval", help="an rb eval folder (results.jsonl, settings.json)")
    ap.add_argument("--grippers", default=DEFAULT_GRIPPER, help="comma-separated")
    ap.add_argument("--method", default="reorientbot")
    ap.add_argument("--seed", type=int, default=0, help="run seed of the records rerun")
    ap.add_argument("--n", type=int, default=n, help=f"{stage} records per gripper (the first ones)")


def failed_records(
    folder: Path, grippers: list[str], method: str, seed: int, stage: str, n: int
) -> tuple[dict, list[dict]]:
    """The folder's settings, and the first ``n`` records per gripper of ``method`` and run ``seed`` that failed at
    ``stage``."""
    from rb.eval_units import read_results

    settings = json.loads((folder / "settings.json").read_text())
    recs: list[dict] = []
    for gripper in grippers:
        recs += [
            r
            for r in read_results(folder / "results.jsonl")
            if r["gripper"] == gripper
            and r["method"] == method
            and r["run_seed"] == seed
            and r["failure_stage"] == stage
        ][:n]
    return settings, recs


def pipeline_config(settings: dict) -> ConfigDict:
    """The pipeline config of a folder's ``settings.json``, the methods' blocks included.

    A folder written before a setting existed ran as its earliest value did: the robot's capsules
    (``robot_collision``) and the paper's ranking of the learned method (``rank = "validity"``); other settings
    added since keep their defaults.
    """
    from rb import reorient_methods

    config = ConfigDict({"robot_collision": "capsules", **json.loads(json.dumps(settings["config"]))})
    config.methods = reorient_methods.default_config()
    for name, block in settings.get("methods", {}).items():
        base = reorient_methods.base_method(name)
        if name == base:
            if base == "reorientbot" and "rank" not in block:
                block = {**block, "rank": "validity"}
            config.methods[base].update(block)
    return config


def report(summary: dict, rows: list[dict], json_path: str | None) -> None:
    """Prints the summary, and writes it with the per-task rows to ``json_path`` when given."""
    print(json.dumps(summary, indent=1))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1, default=float) + "\n")
