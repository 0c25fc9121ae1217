"""Labelled datasets of the learned scorers: the on-disk format, its reading and its checks.

The resumable writer is :mod:`rbcore.dataset_writer`; the streaming loader that ``learn/`` trains from is
:mod:`rbcore.dataset_loader`.

numpy only (no JAX): the data generators in ``sim/`` and ``plan/`` write with it and ``learn/`` reads with it.

A dataset folder::

    manifest.json                    kind, schema, gripper, classes, generating config, pile seeds per split,
                                     code version, shard size, counts, and ``files``: the sha256 and size of
                                     every data file below (folders written before ``files`` lack it)
    scenes/scene_<pile_seed>.npz     heightmap: float32 (128, 128), stored once per pile (compressed)
    shards/<split>/shard_<k>.npz     per-sample arrays (k: 5 digits) + ``units``: the work units it holds, in
                                     order, and ``unit_rows``: each unit's sample count (compressed; folders
                                     written before ``unit_rows`` lack it)

Heightmaps are heights above the table in metres on the grid of :mod:`rbcore.world` (``HEIGHTMAP_*``: row 0 is
the +y edge, column 0 the -x edge, centred on the pile). Poses follow :mod:`rbcore.geometry` (``(7,) [x, y, z, qw,
qx, qy, qz]``, world frame); grasp points and suction axes are in the object frame. Splits are disjoint by pile
seed.

Per-sample fields (:func:`schema`):

====================  ========  ======  =====================================================================
field                 dtype     shape   meaning
====================  ========  ======  =====================================================================
pile_seed             int64     ()      pile (scene) the sample belongs to; keys ``scenes/``
class_id              int32     ()      target class, index into the manifest's ``classes``
init_pose             float32   (7,)    target's initial pose, world
candidate_pose        float32   (7,)    reorientation candidate pose, world
grasp_point           float32   (3,)    suction contact point, object frame
grasp_axis            float32   (3,)    suction axis direction (unit), object frame
pickable              bool      ()      kind ``pickable``: the grasp is reachable after release at the candidate
graspable             bool      ()      kind ``reorientable``: the grasp is reachable in the pile
placable              bool      ()      kind ``reorientable``: the candidate pose is reachable holding the grasp
reorientable          bool      ()      kind ``reorientable``: a trajectory between them was planned
length                float32   ()      kind ``reorientable``: trajectory length (rad); meaningful where reorientable
====================  ========  ======  =====================================================================

Resumability: the writer works in *units* (e.g. one (pile, target) pair). Units are buffered and written as whole
shards, each listing its units, with an atomic rename; the shards on disk are the record of which units are done,
so a run killed at any point and restarted with the same settings continues without duplicated or lost samples.

Integrity: a file that was cut short, emptied or overwritten after it was written is found by :func:`check_files`
against the manifest's ``files`` (or, for a file it does not record, by reading it in full), and every reader
names a damaged file and how to get it back (:func:`damaged`). Readers check sizes only, which costs a ``stat``
a file; ``rb dataset DIR --verify`` and a resuming writer compare checksums.
"""

import hashlib
import json
import re
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rbcore.errors import DatasetError, unknown
from rbcore.world import HEIGHTMAP_SHAPE

FORMAT_VERSION = 1
KINDS: tuple[str, ...] = ("pickable", "reorientable")
SPLITS: tuple[str, ...] = ("train", "val", "test")

INPUT_FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "pile_seed": ("int64", ()),
    "class_id": ("int32", ()),
    "init_pose": ("float32", (7,)),
    "candidate_pose": ("float32", (7,)),
    "grasp_point": ("float32", (3,)),
    "grasp_axis": ("float32", (3,)),
}
LABEL_FIELDS: dict[str, dict[str, tuple[str, tuple[int, ...]]]] = {
    "pickable": {"pickable": ("bool", ())},
    "reorientable": {
        "graspable": ("bool", ()),
        "placable": ("bool", ()),
        "reorientable": ("bool", ()),
        "length": ("float32", ()),
    },
}
MANIFEST = "manifest.json"
SHARD_RE = re.compile(r"^shard_(\d{5})\.npz$")
_SCENE_RE = re.compile(r"^scene_(\d+)\.npz$")
_ZIP_MAGIC = b"PK\x03\x04"  # an .npz is a zip archive
# Fields that must agree between a folder's manifest and a writer that reopens it.
IDENTITY = ("format_version", "kind", "schema", "gripper", "classes", "config", "seeds", "shard_size")
REGENERATE = (
    "rerun the `rb generate pickable|reorientable` command that wrote this dataset, with the same --out and config "
    "(the config is in its manifest.json): the resumed run replaces damaged files and regenerates their units"
)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise DatasetError(unknown("dataset kind", kind, KINDS))


def schema(kind: str) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Per-sample fields of a dataset kind: ``field -> (dtype name, per-sample shape)``."""
    _check_kind(kind)
    return {**INPUT_FIELDS, **LABEL_FIELDS[kind]}


def schema_json(kind: str) -> dict[str, Any]:
    """The schema of a kind as the manifest records it: ``field -> {"dtype", "shape"}``."""
    return {k: {"dtype": d, "shape": list(s)} for k, (d, s) in schema(kind).items()}


def read_manifest(root: str | Path) -> dict[str, Any]:
    """Reads and checks ``manifest.json`` of a dataset folder."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{root} is not a dataset folder: no {MANIFEST}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None
    missing = [k for k in (*IDENTITY, "counts") if k not in manifest]
    if missing:
        raise DatasetError(f"{path} lacks fields: {', '.join(missing)}")
    _check_kind(manifest["kind"])
    return manifest


def scene_path(root: str | Path, pile_seed: int) -> Path:
    """The scene file of one pile."""
    return Path(root) / "scenes" / f"scene_{int(pile_seed)}.npz"


def shard_paths(root: str | Path, split: str) -> list[Path]:
    """Complete shard files of a split, in index order."""
    folder = Path(root) / "shards" / split
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if SHARD_RE.match(p.name))


def data_files(root: str | Path) -> list[Path]:
    """Every scene and shard file of a folder (not the manifest, temporary files or the writers' lock)."""
    scenes = Path(root) / "scenes"
    found = sorted(p for p in scenes.iterdir() if _SCENE_RE.match(p.name)) if scenes.is_dir() else []
    return found + [p for s in SPLITS for p in shard_paths(root, s)]


class FileProblem(NamedTuple):
    """A damaged file of a dataset folder and what is wrong with it."""

    path: Path
    reason: str


def damaged(problems: Sequence[FileProblem]) -> DatasetError:
    """The error of damaged dataset files: which, what is wrong with each, and how to get them back."""
    listed = "; ".join(f"{p.path} ({p.reason})" for p in problems)
    if len(problems) == 1:
        return DatasetError(f"{problems[0].path} is damaged ({problems[0].reason}); {REGENERATE}")
    return DatasetError(f"{len(problems)} dataset files need regenerating: {listed}; {REGENERATE}")


class _Unreadable(Exception):
    """Why an .npz file cannot be read; :func:`load_npz` turns it into a :class:`DatasetError`."""


def _read_npz(path: Path, fields: Sequence[str] | None) -> dict[str, np.ndarray]:
    try:
        with open(path, "rb") as f:
            head = f.read(len(_ZIP_MAGIC))
    except OSError as e:
        raise _Unreadable("missing" if isinstance(e, FileNotFoundError) else f"cannot be opened: {e}") from None
    if head != _ZIP_MAGIC:
        raise _Unreadable("empty (0 bytes)" if not head else "not an .npz file: it does not start as a zip archive")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in fields or () if k not in z.files]
            if missing:
                raise _Unreadable(f"lacks the arrays {', '.join(missing)}")
            return {k: z[k] for k in (z.files if fields is None else fields)}
    # What numpy and zipfile raise for a cut or overwritten archive (NotImplementedError: a header's garbled flags).
    except (OSError, ValueError, EOFError, NotImplementedError, zipfile.BadZipFile, zlib.error) as e:
        raise _Unreadable(f"truncated or corrupt: {type(e).__name__}: {e}") from None


def load_npz(path: Path, fields: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Arrays of an .npz file (a shard or a scene), each read whole: ``fields`` or, by default, all of them.

    Raises:
      DatasetError: The file is missing, cut short, not an .npz file, or lacks one of ``fields``; the message names
        it and says how to regenerate it.
    """
    try:
        return _read_npz(path, fields)
    except _Unreadable as e:
        raise damaged([FileProblem(path, str(e))]) from None


def load_heightmap(root: str | Path, pile_seed: int) -> np.ndarray:
    """The (128, 128) float32 heightmap of one pile."""
    path = scene_path(root, pile_seed)
    hm = load_npz(path, ["heightmap"])["heightmap"]
    if hm.shape != HEIGHTMAP_SHAPE:
        raise damaged([FileProblem(path, f"heightmap of shape {hm.shape}, expected {HEIGHTMAP_SHAPE}")])
    return hm.astype(np.float32, copy=False)


def file_record(path: Path) -> dict[str, Any]:
    """What the manifest records of a data file: ``{"sha256": hex digest, "bytes": size}``."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return {"sha256": digest.hexdigest(), "bytes": path.stat().st_size}


def _record_problem(path: Path, record: dict[str, Any], full: bool) -> str | None:
    if not path.is_file():
        return "missing"
    size = path.stat().st_size
    if size != record["bytes"]:
        return f"{size} bytes; the manifest records {record['bytes']}"
    if full and file_record(path)["sha256"] != record["sha256"]:
        return "its sha256 differs from the manifest's: changed after it was written"
    return None


def check_files(root: str | Path, manifest: dict[str, Any], full: bool = True) -> list[FileProblem]:
    """The damaged files of a dataset folder.

    Every file that ``manifest["files"]`` records is checked for its presence and size, and with ``full`` for its
    sha256. With ``full``, every data file it does not record (a whole folder written before checksums were
    recorded, or files a killed writer wrote after its last manifest) is read in full instead, which finds cut and
    unreadable files; and a shard that holds samples of a pile whose scene is damaged or missing counts as damaged
    too, since regenerating its units is what writes the scene again.

    Args:
      root: The dataset folder.
      manifest: Its manifest (:func:`read_manifest`).
      full: Compare checksums and read unrecorded files; else only the recorded sizes (a ``stat`` per file).

    Returns:
      One :class:`FileProblem` per damaged file, scenes first.
    """
    root = Path(root)
    records: dict[str, Any] = manifest.get("files", {})
    problems: dict[Path, str] = {}
    for rel, record in records.items():
        reason = _record_problem(root / rel, record, full)
        if reason:
            problems[root / rel] = reason
    if full:
        for path in data_files(root):
            if path.relative_to(root).as_posix() not in records:
                try:
                    arrays = _read_npz(path, None)
                    if path.parent.name == "scenes" and np.shape(arrays.get("heightmap", ())) != HEIGHTMAP_SHAPE:
                        raise _Unreadable(f"holds no heightmap of shape {HEIGHTMAP_SHAPE}")
                except _Unreadable as e:
                    problems[path] = str(e)
        for path in (p for s in SPLITS for p in shard_paths(root, s) if p not in problems):
            for seed in np.unique(load_npz(path, ["pile_seed"])["pile_seed"]):
                scene = scene_path(root, seed)
                if scene in problems or not scene.is_file():
                    problems[path] = f"holds samples of pile {seed}, whose scene {scene.name} is damaged or missing"
                    break
    return sorted((FileProblem(p, r) for p, r in problems.items()), key=lambda p: (p.path.parent.name != "scenes", p))


def verify(root: str | Path) -> dict[str, Any]:
    """Checks every data file of a dataset folder (:func:`check_files`, in full) for ``rb dataset --verify``.

    Returns:
      What was checked: ``files`` in all, how many ``by_checksum`` and how many ``by_reading``, and a ``note`` for
      a folder whose manifest records no checksums.

    Raises:
      DatasetError: Some file is damaged; the message lists every one and says how to regenerate them.
    """
    manifest = read_manifest(root)
    problems = check_files(root, manifest, full=True)
    if problems:
        raise damaged(problems)
    files = data_files(root)
    recorded = manifest.get("files", {})
    out: dict[str, Any] = {"files": len(files)}
    out["by_checksum"] = sum(p.relative_to(root).as_posix() in recorded for p in files)
    out["by_reading"] = len(files) - out["by_checksum"]
    if "files" not in manifest:
        out["note"] = (
            "this manifest records no checksums (the dataset was written before they were recorded): every file was "
            "read in full instead, which finds cut and unreadable files but not every changed byte; resuming the "
            "`rb generate` run that wrote it records them"
        )
    return out


def stats(root: str | Path) -> dict[str, Any]:
    """What a dataset folder holds: samples and positive rate of each label per split, per class (train split),
    the median trajectory length of reorientable positives, and the size on disk. Reads one shard at a time."""
    root = Path(root)
    m = read_manifest(root)
    problems = check_files(root, m, full=False)
    if problems:
        raise damaged(problems)
    kind, classes = m["kind"], list(m["classes"])
    labels = [f for f, (t, _) in LABEL_FIELDS[kind].items() if t == "bool"]
    fields = ["class_id", *labels, *(["length"] if kind == "reorientable" else [])]
    out: dict[str, Any] = {"kind": kind, "gripper": m["gripper"], "code_version": m["code_version"]}
    for split in SPLITS:
        n, pos = 0, dict.fromkeys(labels, 0)
        per_class = np.zeros((len(classes), 2))  # per class: samples, positives of the last label
        lengths: list[np.ndarray] = []
        for path in shard_paths(root, split):
            z = load_npz(path, fields)
            n += len(z["class_id"])
            for label in labels:
                pos[label] += int(z[label].sum())
            cid = z["class_id"].astype(np.intp)
            per_class[:, 0] += np.bincount(cid, minlength=len(classes))
            per_class[:, 1] += np.bincount(cid, weights=z[labels[-1]].astype(float), minlength=len(classes))
            if kind == "reorientable":
                lengths.append(z["length"][z["reorientable"]])
        rates = {k: round(v / n, 4) if n else None for k, v in pos.items()}
        row: dict[str, Any] = {"samples": n, "positive_rate": rates}
        if split == "train":
            row[f"{labels[-1]}_rate_per_class"] = {
                c: round(float(k / s), 4) for c, (s, k) in zip(classes, per_class, strict=True) if s
            }
        if lengths and sum(len(x) for x in lengths):
            row["length_median_rad"] = round(float(np.median(np.concatenate(lengths))), 3)
        out[split] = row
    out["scenes"] = len(list((root / "scenes").glob("*.npz")))
    out["bytes_on_disk"] = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    return out
