"""One unit of ``rb eval``'s work (a task with a gripper, a method and a run seed): its run and its record.

The run loop (:mod:`rb.evaluation`) hands units to a process pool; what a worker process holds and runs, the JSON
line it returns for ``results.jsonl`` and the reading of that file back are kept together here, so that the record's
fields are written in one place. With ``rb eval --videos failed`` every unit records its states
(:class:`rb.video.Recorder`: a qpos per frame) and the worker renders the video of a failed one that executed a
motion (a unit whose planning failed before any motion has nothing to show), returned with its record for the run
loop to write (``videos/``; on a Ray cluster the workers' disks are not the driver's); the record is the same as
without videos.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ml_collections import ConfigDict

from rb import video
from rb.eval_records import DIRECT
from rb.eval_tasks import EvalTask
from rbcore.errors import RbError
from sim.grippers import GripperSpec

RESULTS_FILE = "results.jsonl"
VIDEOS_DIR = "videos"  # rb eval --videos: OUT/videos/<video_name>.mp4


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
        "reorientations": int(r.reorientations),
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
        "reorient_screened": r.reorient_screened,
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


def init_worker(config_json: str, layout: str, videos: str = "none") -> None:
    """Pool initializer: the config, layout and which units' videos to render (:data:`rb.video.EVAL_VIDEOS`), once
    per process."""
    from sim import shelf

    _WORKER_STATE["config"] = ConfigDict(json.loads(config_json))
    _WORKER_STATE["shelf"] = shelf.layout_config(layout)
    _WORKER_STATE["videos"] = videos


def video_name(record: dict[str, Any]) -> str:
    """The file name (no suffix) of a unit's video, from its record: ``<gripper>_<method>_<task>_seed<k>``, the
    task's ``:`` written ``_`` (``i_shape_heuristic_1_front_seed0``)."""
    task = str(record["task"]).replace(":", "_")
    return f"{record['gripper']}_{record['method']}_{task}_seed{record['run_seed']}"


def _wants_video(mode: str, record: dict[str, Any], trajectory: video.Trajectory) -> bool:
    """Whether ``--videos mode`` asks for this unit's video: a failed unit that executed a motion."""
    return mode == "failed" and not record["success"] and trajectory.moved


def unit_worker(unit: Unit, pile) -> tuple[dict[str, Any], video.Clip | None]:
    """The record of one unit on its task's pile (read by the run loop and sent here), and its video when
    ``--videos`` asks for it (:func:`init_worker`), rendered here after the record is made."""
    from rb import pipeline
    from sim import task

    t0 = time.perf_counter()
    t = unit.task
    try:
        ts = task.build_task_scene(
            task.Task(t.pile_seed, t.face, t.target),
            unit.gripper,
            pile=pile,
            shelf_config=_WORKER_STATE["shelf"],
            collision=_WORKER_STATE["config"].robot_collision,
        )
    except Exception as e:
        return error_record(unit, f"{type(e).__name__}: {e}", time.perf_counter() - t0), None
    direct = unit.method == DIRECT
    mode = _WORKER_STATE.get("videos", "none")
    recorder = None if mode == "none" else video.Recorder()
    try:
        r = pipeline.run_task(
            ts,
            method=None if direct else unit.method,
            seed=unit.run_seed,
            config=_WORKER_STATE["config"],
            try_direct=direct,
            recorder=recorder,
        )
    except Exception as e:  # recorded, so that one bad unit neither stops nor blocks the run
        return error_record(unit, f"{type(e).__name__}: {e}", time.perf_counter() - t0), None
    record = _record(unit, r, time.perf_counter() - t0)
    if recorder is None:
        return record, None
    trajectory = recorder.trajectory()
    if not _wants_video(mode, record, trajectory):
        return record, None
    try:
        return record, video.clip(ts.world.model, trajectory, video.captions(r))
    except Exception as e:  # a video that cannot be made must not cost the unit's record
        return record, video.Clip("", b"", f"no video written: {type(e).__name__}: {e}")


def error_record(unit: Unit, message: str, wall: float) -> dict[str, Any]:
    """The JSON line of a unit that raised: failed, ``failure_stage = "error"``."""
    return {
        **_unit_fields(unit),
        "direct_planned": False,
        "direct_stage": "",
        "reoriented": False,
        "reorientations": 0,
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
