"""The resumable writer of labelled dataset folders (the format is :mod:`rbcore.dataset`).

A generation run is long, and a run killed or resumed at any point must neither lose nor duplicate samples: units
are buffered and written as whole shards with an atomic rename, the shards on disk say which units are done, and
the manifest records each file's checksum as it is written. Reopening a folder checks every file against those
checksums and deletes the damaged ones, so their units are written again rather than trained on.
"""

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rbcore.dataset import (
    FORMAT_VERSION,
    IDENTITY,
    MANIFEST,
    SHARD_RE,
    SPLITS,
    FileProblem,
    check_files,
    data_files,
    file_record,
    load_npz,
    read_manifest,
    scene_path,
    schema,
    schema_json,
    shard_paths,
)
from rbcore.errors import DatasetError, unknown
from rbcore.folder_lock import LOCK_FILE
from rbcore.version import code_version
from rbcore.world import HEIGHTMAP_SHAPE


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


class DatasetWriter:
    """Writes a labelled dataset folder unit by unit; resumable after a kill.

    Opening a folder that already holds this run (same kind, schema, gripper, classes, config, seeds, shard size)
    resumes it: :meth:`is_done` tells which units are on disk; leftover temporary files are removed. Its damaged
    files (:func:`rbcore.dataset.check_files`, in full) are deleted, so that the units of a damaged shard, and of a
    shard that holds samples of a pile whose scene is damaged, are not done and get written again; :attr:`replaced`
    lists them. A folder that holds anything else raises :class:`DatasetError`. Use as a context manager, or call
    :meth:`close` to write the last, partial shard.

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
        self.schema = schema(kind)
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
        self._split_of = seen
        self.shard_size = int(shard_size)
        self.classes = tuple(classes)
        identity = {
            "format_version": FORMAT_VERSION,
            "kind": kind,
            "schema": schema_json(kind),
            "gripper": gripper,
            "classes": list(self.classes),
            "config": _to_json(dict(config)),
            "seeds": {s: sorted(int(x) for x in splits[s]) for s in SPLITS if s in splits},
            "shard_size": self.shard_size,
        }
        self._manifest = self._open(identity)
        self._files: dict[str, dict[str, Any]] = self._manifest.setdefault("files", {})
        self.replaced: list[FileProblem] = self._repair()
        self._buffers: dict[str, list[tuple[str, dict[str, np.ndarray]]]] = {s: [] for s in identity["seeds"]}
        self._done: set[str] = set()
        self._next_shard: dict[str, int] = {}
        self._counts: dict[str, dict[str, int]] = {}
        for s in identity["seeds"]:
            paths = shard_paths(self.root, s)
            n = 0
            for p in paths:
                z = load_npz(p, ["units", "pile_seed"])
                self._done.update(str(u) for u in z["units"])
                n += len(z["pile_seed"])
            self._next_shard[s] = int(SHARD_RE.match(paths[-1].name).group(1)) + 1 if paths else 0  # type: ignore[union-attr]
            self._counts[s] = {"samples": n, "shards": len(paths)}
        self._write_manifest()

    def _open(self, identity: dict[str, Any]) -> dict[str, Any]:
        if (self.root / MANIFEST).exists():
            old = read_manifest(self.root)
            diff = [k for k in IDENTITY if old.get(k) != identity[k]]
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
        return {**identity, "code_version": code_version(), "files": {}}

    def _repair(self) -> list[FileProblem]:
        """Deletes the damaged files of a reopened folder; records the checksums of sound ones it lacks."""
        problems = check_files(self.root, self._manifest, full=True)
        for problem in problems:
            problem.path.unlink(missing_ok=True)
            self._files.pop(self._relative(problem.path), None)
        for path in data_files(self.root):
            if self._relative(path) not in self._files:
                self._files[self._relative(path)] = file_record(path)
        return problems

    def _relative(self, path: Path) -> str:
        return path.relative_to(self.root).as_posix()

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
            self._files[self._relative(path)] = file_record(path)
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
        self._files[self._relative(path)] = file_record(path)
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
