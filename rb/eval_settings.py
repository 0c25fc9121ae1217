"""What the results of ``rb eval`` depend on: the run's spec, checked before any work, and ``settings.json``.

A folder is resumed, and gains methods, only under the settings it was evaluated with; the rules for that, and the
record they compare against, are kept here apart from the run loop.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ml_collections import ConfigDict

from rb.eval_tasks import N_TASK_SEEDS, pile_config
from rb.eval_units import RESULTS_FILE, read_results
from rb.video import EVAL_VIDEOS
from rbcore.errors import ConfigError, SceneError, unknown
from sim.grippers import GripperSpec

if TYPE_CHECKING:
    from rb.executors import Executor

SETTINGS_FILE = "settings.json"  # what the results depend on besides the units: a resume must match it


@dataclass(frozen=True)
class EvalSpec:
    """What one ``rb eval`` run evaluates (validated by :func:`validate`).

    Attributes:
      out: Output folder.
      grippers: The grippers (resolved where the names come in: ``rb eval --gripper``).
      methods: Reorientation method names (none: the direct filter alone).
      tasks: Task seeds (:func:`rb.eval_tasks.parse_task_seeds`).
      seeds: Run seeds of the methods.
      pile_dir: A pile folder (``rb generate piles``), or None to simulate the evaluation piles into ``out/piles``.
      layout: Shelf layout (:data:`sim.shelf.LAYOUTS`).
      config: The pipeline config (:func:`rb.pipeline.default_config` with overrides).
      workers: Processes (of the default executor).
      executor: Where the units run (:mod:`rb.executors`); None: a process pool of ``workers``.
      videos: Which units' videos to write (:data:`rb.video.EVAL_VIDEOS`: ``none``, ``failed``); an output, not a
        setting: the records and ``settings.json`` do not depend on it.
    """

    out: Path
    grippers: tuple[GripperSpec, ...]
    methods: tuple[str, ...]
    tasks: tuple[int, ...]
    seeds: tuple[int, ...]
    pile_dir: Path | None
    layout: str
    config: ConfigDict
    workers: int
    executor: Executor | None = None
    videos: str = "none"


def validate(spec: EvalSpec) -> None:
    """One-line errors for bad input, before any work is done."""
    from rb import pipeline, reorient_methods
    from sim import shelf

    for m in spec.methods:
        if m not in reorient_methods.METHODS:
            raise ConfigError(unknown("method", m, reorient_methods.METHODS))
    if not spec.tasks or min(spec.tasks) < 0 or max(spec.tasks) >= N_TASK_SEEDS:
        raise ConfigError(f"task seeds must lie in 0-{N_TASK_SEEDS - 1}, got {list(spec.tasks)[:10]}")
    if spec.pile_dir is not None and not spec.pile_dir.is_dir():
        raise SceneError(f"pile folder {spec.pile_dir} does not exist; make it with `rb generate piles --out DIR`")
    if spec.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {spec.workers}")
    if spec.videos not in EVAL_VIDEOS:
        raise ConfigError(unknown("--videos choice", spec.videos, EVAL_VIDEOS))
    if not spec.seeds:
        raise ConfigError("at least one run seed is needed")
    shelf.layout_config(spec.layout)
    pipeline.validate_config(spec.config)
    if any(reorient_methods.base_method(m) == "reorientbot" for m in spec.methods):
        from rb import selection

        for g in spec.grippers:  # the scorers' errors (missing, other gripper or kind) before any work
            selection.load_scorers(g, str(spec.config.methods.reorientbot.scorers))
            selection.warn_scorer_world(g, spec.config)


def _settings(spec: EvalSpec) -> dict[str, Any]:
    """What the results depend on: the shared settings, and each method's own config block (its variant's, with the
    variant's overrides applied)."""

    config = json.loads(spec.config.to_json())
    methods = config.pop("methods")
    return {
        "layout": spec.layout,
        "pile_dir": str(spec.pile_dir) if spec.pile_dir else None,
        "pile_config": pile_config(),
        "config": config,
        "methods": {m: _method_block(spec, m, methods) for m in spec.methods},
    }


def _method_block(spec: EvalSpec, name: str, methods: dict[str, Any]) -> dict[str, Any]:
    """A method's settings; for the learned ones, with the checksums of the scorer weights it loads (per gripper and
    kind), so that a resume after the weights changed (a retraining, other shipped scorers) is refused."""
    from rb import reorient_methods

    block = reorient_methods.method_settings(name, methods)
    if reorient_methods.base_method(name) == "reorientbot":
        from learn.scorer import META_FILE
        from rb.selection import scorer_dir

        def checksum(kind: str, g: GripperSpec) -> str:  # read afresh: the loaded scorers are cached per folder
            meta = scorer_dir(kind, g, str(block["scorers"])) / META_FILE
            return str(json.loads(meta.read_text())["weights_sha256"])

        block["scorer_weights"] = {
            g.name: {k: checksum(k, g) for k in ("pickable", "reorientable")} for g in spec.grippers
        }
    return block


def check_settings(spec: EvalSpec) -> None:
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
    keys += [f"methods.{m}" for m, block in now["methods"].items() if not _same_block(before["methods"].get(m), block)]
    if keys:
        raise ConfigError(
            f"{spec.out} was evaluated with other settings ({', '.join(keys)} differ; see {path}); "
            "resume with the same ones or use another --out"
        )
    blocks = {m: _merged_block(before["methods"].get(m), block) for m, block in now["methods"].items()}
    merged = {**before, "methods": {**before["methods"], **blocks}}
    if merged != before:
        path.write_text(json.dumps(merged, indent=1) + "\n")


def _same_block(before: dict[str, Any] | None, now: dict[str, Any]) -> bool:
    """Whether a method's block in the folder (None: not there yet) admits this run's: the same settings, and the
    same scorer weights for every gripper both name (a run of one gripper resumes a folder of two)."""
    if before is None:
        return True
    weights_before, weights_now = before.get("scorer_weights", {}), now.get("scorer_weights", {})
    rest = {k: v for k, v in before.items() if k != "scorer_weights"} == {
        k: v for k, v in now.items() if k != "scorer_weights"
    }
    return rest and all(weights_before[g] == w for g, w in weights_now.items() if g in weights_before)


def _merged_block(before: dict[str, Any] | None, now: dict[str, Any]) -> dict[str, Any]:
    """A method's block after this run: the folder's, with the scorer weights of the grippers it adds."""
    if before is None or "scorer_weights" not in now:
        return now
    return {**now, "scorer_weights": {**before.get("scorer_weights", {}), **now["scorer_weights"]}}


def _upgrade_settings(before: dict[str, Any], out: Path) -> dict[str, Any]:
    """Settings of earlier formats in today's: a folder written before the robot had a choice of collision
    models ran with its capsules (``config.robot_collision``); in the first format (every method's block inside
    ``config``) the blocks of the methods that have results become that method's settings."""
    config = before.get("config")
    if isinstance(config, dict) and "robot_collision" not in config:
        before = {**before, "config": {**config, "robot_collision": "capsules"}}
    if "methods" in before:
        return before
    config = dict(before["config"])
    blocks = config.pop("methods", {})
    ran = {r["method"] for r in read_results(out / RESULTS_FILE)} if (out / RESULTS_FILE).is_file() else set()
    return {**before, "config": config, "methods": {m: b for m, b in blocks.items() if m in ran}}
