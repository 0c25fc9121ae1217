"""Labelled datasets of the learned scorers: the on-disk format and a resumable writer.

The streaming loader that ``learn/`` trains from is :mod:`rbcore.dataset_loader`.

numpy only (no JAX): the data generators in ``sim/`` and ``plan/`` write with it and ``learn/`` reads with it.

A dataset folder::

    manifest.json                    kind, schema, gripper, classes, generating config, pile seeds per split,
                                     code version, shard size, counts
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
"""

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rbcore.errors import DatasetError, unknown
from rbcore.folder_lock import LOCK_FILE
from rbcore.version import code_version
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
_SHARD_RE = re.compile(r"^shard_(\d{5})\.npz$")
# Fields that must agree between a folder's manifest and a writer that reopens it.
_IDENTITY = ("format_version", "kind", "schema", "gripper", "classes", "config", "seeds", "shard_size")


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise DatasetError(unknown("dataset kind", kind, KINDS))


def schema(kind: str) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Per-sample fields of a dataset kind: ``field -> (dtype name, per-sample shape)``."""
    _check_kind(kind)
    return {**INPUT_FIELDS, **LABEL_FIELDS[kind]}


def _schema_json(kind: str) -> dict[str, Any]:
    return {k: {"dtype": d, "shape": list(s)} for k, (d, s) in schema(kind).items()}


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, obj: Any) -> None:
    _atomic_write_bytes(path, lambda f: f.write((json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()))


def _to_json(obj: Any) -> Any:
    """A JSON-normal copy (tuples to lists, via a dump/load round trip)."""
    try:
        return json.loads(json.dumps(obj, sort_keys=True))
    except TypeError as e:
        raise DatasetError(f"the generating config is not JSON-serialisable: {e}") from None


def read_manifest(root: str | Path) -> dict[str, Any]:
    """Reads and checks ``manifest.json`` of a dataset folder."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{root} is not a dataset folder: no {MANIFEST}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None
    missing = [k for k in (*_IDENTITY, "counts") if k not in manifest]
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
    return sorted(p for p in folder.iterdir() if _SHARD_RE.match(p.name))


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an .npz file (a shard or a scene), read whole; an unreadable file is a :class:`DatasetError`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise DatasetError(f"cannot read {path}: {e}") from None


def load_heightmap(root: str | Path, pile_seed: int) -> np.ndarray:
    """The (128, 128) float32 heightmap of one pile."""
    path = scene_path(root, pile_seed)
    if not path.is_file():
        raise DatasetError(f"scene of pile {pile_seed} missing: {path}")
    hm = load_npz(path).get("heightmap")
    if hm is None or hm.shape != HEIGHTMAP_SHAPE:
        raise DatasetError(f"{path}: expected heightmap {HEIGHTMAP_SHAPE}, got {None if hm is None else hm.shape}")
    return hm.astype(np.float32, copy=False)


class DatasetWriter:
    """Writes a labelled dataset folder unit by unit; resumable after a kill.

    Opening a folder that already holds this run (same kind, schema, gripper, classes, config, seeds, shard size)
    resumes it: :meth:`is_done` tells which units are on disk; leftover temporary files are removed. A folder that
    holds anything else raises :class:`DatasetError`. Use as a context manager, or call :meth:`close` to write the
    last, partial shard.

    Args:
      out_dir: The dataset folder (created if missing).
      kind: ``"pickable"`` or ``"reorientable"``.
      config: The generating config (JSON-serialisable mapping), recorded and compared on resume.
      gripper: Gripper name.
      classes: Class list; ``class_id`` indexes it.
      shard_size: Samples per shard (a shard holds whole units, so it may hold more).
      splits: Pile seeds of each split (a subset of ``train``, ``val``, ``test``); disjoint.
    """

    def __init__(
        self,
        out_dir: str | Path,
        kind: str,
        config: Mapping[str, Any],
        gripper: str,
        classes: Sequence[str],
        shard_size: int,
        splits: Mapping[str, Sequence[int]],
    ):
        _check_kind(kind)
        if shard_size < 1:
            raise DatasetError(f"shard_size must be >= 1, got {shard_size}")
        for s in splits:
            if s not in SPLITS:
                raise DatasetError(unknown("split", s, SPLITS))
        seen: dict[int, str] = {}
        for s, seeds in splits.items():
            for seed in seeds:
                if int(seed) in seen:
                    raise DatasetError(f"pile seed {seed} is in both splits {seen[int(seed)]!r} and {s!r}")
                seen[int(seed)] = s
        self.root = Path(out_dir)
        self.kind = kind
        self.schema = schema(kind)
        self._split_of = seen
        self.shard_size = int(shard_size)
        self.classes = tuple(classes)
        identity = {
            "format_version": FORMAT_VERSION,
            "kind": kind,
            "schema": _schema_json(kind),
            "gripper": gripper,
            "classes": list(self.classes),
            "config": _to_json(dict(config)),
            "seeds": {s: sorted(int(x) for x in splits[s]) for s in SPLITS if s in splits},
            "shard_size": self.shard_size,
        }
        self._manifest = self._open(identity)
        self._buffers: dict[str, list[tuple[str, dict[str, np.ndarray]]]] = {s: [] for s in identity["seeds"]}
        self._done: set[str] = set()
        self._next_shard: dict[str, int] = {}
        self._counts: dict[str, dict[str, int]] = {}
        for s in identity["seeds"]:
            paths = shard_paths(self.root, s)
            n = 0
            for p in paths:
                z = load_npz(p)
                self._done.update(str(u) for u in z["units"])
                n += len(z["pile_seed"])
            self._next_shard[s] = int(_SHARD_RE.match(paths[-1].name).group(1)) + 1 if paths else 0  # type: ignore[union-attr]
            self._counts[s] = {"samples": n, "shards": len(paths)}
        self._write_manifest()

    def _open(self, identity: dict[str, Any]) -> dict[str, Any]:
        if (self.root / MANIFEST).exists():
            old = read_manifest(self.root)
            diff = [k for k in _IDENTITY if old.get(k) != identity[k]]
            if diff:
                raise DatasetError(
                    f"{self.root} holds another run's data (differs in: {', '.join(diff)}); "
                    "use a new folder or delete this one"
                )
            for tmp in self.root.rglob("*.tmp"):
                tmp.unlink()
            return old
        if self.root.exists() and any(p.name != LOCK_FILE for p in self.root.iterdir()):
            raise DatasetError(f"{self.root} is not empty and has no {MANIFEST}; use an empty or new folder")
        (self.root / "scenes").mkdir(parents=True, exist_ok=True)
        for s in identity["seeds"]:
            (self.root / "shards" / s).mkdir(parents=True, exist_ok=True)
        return {**identity, "code_version": code_version()}

    def _write_manifest(self) -> None:
        self._manifest["counts"] = {
            **self._counts,
            "units_done": len(self._done) + sum(len(b) for b in self._buffers.values()),
        }
        _write_json(self.root / MANIFEST, self._manifest)

    def is_done(self, unit_id: str) -> bool:
        """Whether a unit was written (on disk, or buffered by this writer)."""
        return unit_id in self._done or any(u == unit_id for b in self._buffers.values() for u, _ in b)

    def _validate(self, samples: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        missing = sorted(set(self.schema) - set(samples))
        extra = sorted(set(samples) - set(self.schema))
        if missing or extra:
            raise DatasetError(
                f"samples of kind {self.kind!r}: missing {missing}, unexpected {extra}; "
                f"fields: {', '.join(self.schema)}"
            )
        n = len(np.asarray(samples["pile_seed"]).reshape(-1))
        out = {}
        for k, (dtype, shape) in self.schema.items():
            a = np.asarray(samples[k])
            if a.shape != (n, *shape):
                raise DatasetError(f"field {k!r}: expected shape {(n, *shape)}, got {a.shape}")
            if dtype == "bool" and a.dtype != np.bool_:
                raise DatasetError(f"field {k!r}: expected bool, got {a.dtype}")
            out[k] = a.astype(dtype, copy=False)
        bad = (out["class_id"] < 0) | (out["class_id"] >= len(self.classes))
        if bad.any():
            raise DatasetError(f"class_id {out['class_id'][bad][0]} out of range; {len(self.classes)} classes")
        return out

    def write_unit(
        self,
        unit_id: str,
        split: str,
        samples: Mapping[str, np.ndarray],
        heightmaps: Mapping[int, np.ndarray] | None = None,
    ) -> None:
        """Adds one work unit's samples.

        Args:
          unit_id: Unique name of the unit (e.g. ``"pile1003_target0"``); a unit already written is an error.
          split: Split of the unit; every sample's ``pile_seed`` must be one of its seeds.
          samples: ``field -> (n, *shape)`` arrays of :func:`schema` (n may be 0).
          heightmaps: ``pile_seed -> (128, 128)`` heightmaps of piles whose scene file is not written yet.
        """
        if split not in self._buffers:
            raise DatasetError(unknown("split", split, self._buffers))
        if self.is_done(unit_id):
            raise DatasetError(f"unit {unit_id!r} is already written")
        arrays = self._validate(samples)
        for seed, hm in (heightmaps or {}).items():
            path = scene_path(self.root, seed)
            if path.exists():
                continue
            hm = np.asarray(hm, dtype=np.float32)
            if hm.shape != HEIGHTMAP_SHAPE:
                raise DatasetError(f"heightmap of pile {seed}: expected {HEIGHTMAP_SHAPE}, got {hm.shape}")
            _atomic_write_bytes(path, lambda f, hm=hm: np.savez_compressed(f, heightmap=hm))
        for seed in np.unique(arrays["pile_seed"]):
            if self._split_of.get(int(seed)) != split:
                raise DatasetError(
                    f"pile seed {seed} is not a {split!r} seed (its split: {self._split_of.get(int(seed))})"
                )
            if not scene_path(self.root, seed).exists():
                raise DatasetError(f"unit {unit_id!r}: no heightmap given or stored for pile {seed}")
        self._buffers[split].append((unit_id, arrays))
        if sum(len(a["pile_seed"]) for _, a in self._buffers[split]) >= self.shard_size:
            self._flush(split)

    def _flush(self, split: str) -> None:
        units = self._buffers[split]
        if not units:
            return
        arrays = {k: np.concatenate([a[k] for _, a in units]) for k in self.schema}
        names = np.array([u for u, _ in units], dtype=str)
        path = self.root / "shards" / split / f"shard_{self._next_shard[split]:05d}.npz"
        rows = np.array([len(a["pile_seed"]) for _, a in units], dtype=np.int64)
        payload: dict[str, Any] = {"units": names, "unit_rows": rows, **arrays}
        _atomic_write_bytes(path, lambda f: np.savez_compressed(f, **payload))
        self._next_shard[split] += 1
        self._done.update(names.tolist())
        self._counts[split]["samples"] += len(arrays["pile_seed"])
        self._counts[split]["shards"] += 1
        self._buffers[split] = []
        self._write_manifest()

    def close(self) -> None:
        """Writes the buffered units as a last shard per split and updates the manifest."""
        for s in self._buffers:
            self._flush(s)

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.close()


def stats(root: str | Path) -> dict[str, Any]:
    """What a dataset folder holds: samples and positive rate of each label per split, per class (train split),
    the median trajectory length of reorientable positives, and the size on disk. Reads one shard at a time."""
    root = Path(root)
    m = read_manifest(root)
    kind, classes = m["kind"], list(m["classes"])
    labels = [f for f, (t, _) in LABEL_FIELDS[kind].items() if t == "bool"]
    out: dict[str, Any] = {"kind": kind, "gripper": m["gripper"], "code_version": m["code_version"]}
    for split in SPLITS:
        n, pos = 0, dict.fromkeys(labels, 0)
        per_class = np.zeros((len(classes), 2))  # per class: samples, positives of the last label
        lengths: list[np.ndarray] = []
        for path in shard_paths(root, split):
            z = load_npz(path)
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
