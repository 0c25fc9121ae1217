"""Streaming a labelled dataset folder into batches: :class:`ShardDataset` yields :class:`Batch` es.

Training reads datasets far larger than memory, so one split is read shard by shard, shuffled within a small
buffer of shards, and joined with the per-pile heightmaps on the fly. The folder format it reads is that of
:mod:`rbcore.dataset`; numpy only, like the rest of ``rbcore``.
"""

from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rbcore.dataset import SPLITS, check_files, damaged, load_heightmap, load_npz, read_manifest, schema, shard_paths
from rbcore.errors import DatasetError, unknown
from rbcore.world import HEIGHTMAP_SHAPE


class Batch(NamedTuple):
    """A batch of B samples. Label fields not of the dataset's kind are None.

    Attributes:
      heightmap: (B, 128, 128) float32 pile heightmaps (m), gathered by ``pile_seed``.
      pile_seed: (B,) int64.
      class_id: (B,) int32.
      init_pose: (B, 7) float32 target initial pose, world.
      candidate_pose: (B, 7) float32 candidate pose, world.
      grasp_point: (B, 3) float32, object frame.
      grasp_axis: (B, 3) float32, object frame.
      pickable: (B,) bool or None.
      graspable: (B,) bool or None.
      placable: (B,) bool or None.
      reorientable: (B,) bool or None.
      length: (B,) float32 or None (rad; meaningful where ``reorientable``).
    """

    heightmap: np.ndarray
    pile_seed: np.ndarray
    class_id: np.ndarray
    init_pose: np.ndarray
    candidate_pose: np.ndarray
    grasp_point: np.ndarray
    grasp_axis: np.ndarray
    pickable: np.ndarray | None = None
    graspable: np.ndarray | None = None
    placable: np.ndarray | None = None
    reorientable: np.ndarray | None = None
    length: np.ndarray | None = None


class ShardDataset:
    """Streams one split of a dataset folder as :class:`Batch` es, shard by shard.

    Memory holds at most ``buffer_shards`` shards plus the heightmap cache (64 KiB per pile). With an ``rng``,
    shard order is permuted and samples are shuffled within a buffer of ``buffer_shards`` shards; without, the
    order is the on-disk order. Each ``iter()`` is one epoch; the same generator state gives the same order.

    Args:
      root: Dataset folder.
      split: ``train``, ``val`` or ``test``.
      batch_size: Samples per batch.
      rng: Shuffling generator, or None for on-disk order.
      buffer_shards: Shards loaded and shuffled together.
      drop_remainder: Drop the last, smaller batch of an epoch (constant shapes for a jitted step).
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        batch_size: int,
        rng: np.random.Generator | None = None,
        buffer_shards: int = 4,
        drop_remainder: bool = False,
    ):
        if split not in SPLITS:
            raise DatasetError(unknown("split", split, SPLITS))
        if batch_size < 1 or buffer_shards < 1:
            raise DatasetError(f"batch_size and buffer_shards must be >= 1, got {batch_size}, {buffer_shards}")
        self.root = Path(root)
        self.manifest = read_manifest(root)
        self.kind: str = self.manifest["kind"]
        self.classes: tuple[str, ...] = tuple(self.manifest["classes"])
        self.split = split
        self.batch_size = batch_size
        self.rng = rng
        self.buffer_shards = buffer_shards
        self.drop_remainder = drop_remainder
        self.shards = shard_paths(root, split)
        self.fields = tuple(schema(self.kind))
        self._heightmaps: dict[int, np.ndarray] = {}

    @property
    def num_samples(self) -> int:
        """Samples in the split (from the shards on disk)."""
        return sum(len(load_npz(p, ["pile_seed"])["pile_seed"]) for p in self.shards)

    def check(self) -> None:
        """Checks the files of the split up front, so that a damaged one stops a run before it starts.

        Checks every recorded file's size (:func:`rbcore.dataset.check_files`, a ``stat`` each), every shard's
        sample list, and every heightmap those samples need (read whole, and kept in the cache that iterating fills
        anyway). Shard arrays are read only when iterating; ``rb dataset --verify`` checks their checksums.

        Raises:
          DatasetError: A file is damaged; the message names it and says how to regenerate it.
        """
        problems = check_files(self.root, self.manifest, full=False)
        if problems:
            raise damaged(problems)
        for p in self.shards:
            for seed in np.unique(load_npz(p, ["pile_seed"])["pile_seed"]):
                self.heightmap(seed)

    def num_batches(self) -> int:
        """Batches per epoch."""
        n = self.num_samples
        return n // self.batch_size if self.drop_remainder else -(-n // self.batch_size)

    def heightmap(self, pile_seed: int) -> np.ndarray:
        """A pile's heightmap (cached)."""
        seed = int(pile_seed)
        if seed not in self._heightmaps:
            self._heightmaps[seed] = load_heightmap(self.root, seed)
        return self._heightmaps[seed]

    def _batch(self, arrays: dict[str, np.ndarray]) -> Batch:
        hm = np.stack([self.heightmap(s) for s in arrays["pile_seed"]]) if len(arrays["pile_seed"]) else None
        if hm is None:
            hm = np.zeros((0, *HEIGHTMAP_SHAPE), np.float32)
        return Batch(heightmap=hm, **arrays)

    def __iter__(self) -> Iterator[Batch]:
        order = np.arange(len(self.shards))
        if self.rng is not None:
            order = self.rng.permutation(order)
        pending: dict[str, np.ndarray] | None = None
        for start in range(0, len(order), self.buffer_shards):
            loaded = [load_npz(self.shards[i], self.fields) for i in order[start : start + self.buffer_shards]]
            if pending is not None:
                loaded.insert(0, pending)
            buf = {f: np.concatenate([s[f] for s in loaded]) for f in self.fields}
            n = len(buf["pile_seed"])
            if self.rng is not None:
                perm = self.rng.permutation(n)
                buf = {f: a[perm] for f, a in buf.items()}
            full = n - n % self.batch_size
            for i in range(0, full, self.batch_size):
                yield self._batch({f: a[i : i + self.batch_size] for f, a in buf.items()})
            pending = {f: a[full:] for f, a in buf.items()}
        if pending is not None and len(pending["pile_seed"]) and not self.drop_remainder:
            yield self._batch(pending)
