"""A small separable synthetic problem in the dataset format of :mod:`rbcore.dataset`, for tests and benchmarks.

numpy only. Labels are simple functions of the inputs, so a working model and training loop must learn them:

- ``pickable``: the candidate pose is high (z > 0.2 m).
- ``graspable``: the grasp axis points along +z of the object frame; ``placable``: z > 0.2 m as above;
  ``reorientable``: both; ``length``: 1 + 4 x the xy distance (m) between initial and candidate pose (rad).
"""

import time
from pathlib import Path

import numpy as np

from rbcore.dataset import schema
from rbcore.dataset_writer import DatasetWriter
from rbcore.geometry import random_quat
from rbcore.world import HEIGHTMAP_SHAPE
from sim.grippers import DEFAULT_GRIPPER

CLASSES: tuple[str, ...] = ("box_a", "box_b", "bottle")
Z_THRESHOLD = 0.2


def synthetic_unit(rng: np.random.Generator, kind: str, pile_seed: int, n: int) -> dict[str, np.ndarray]:
    """``n`` samples of one (pile, target) unit: ``field -> (n, *shape)`` arrays of the kind's schema."""
    init = np.concatenate([rng.uniform([0.35, -0.15, 0.02], [0.65, 0.15, 0.1], (1, 3)), random_quat(rng, 1)], -1)
    cand = np.concatenate([rng.uniform([0.3, -0.2, 0.05], [0.7, 0.2, 0.35], (n, 3)), random_quat(rng, n)], -1)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    out: dict[str, np.ndarray] = {
        "pile_seed": np.full(n, pile_seed, np.int64),
        "class_id": np.full(n, rng.integers(len(CLASSES)), np.int32),
        "init_pose": np.repeat(init, n, 0).astype(np.float32),
        "candidate_pose": cand.astype(np.float32),
        "grasp_point": rng.uniform(-0.05, 0.05, (n, 3)).astype(np.float32),
        "grasp_axis": axis.astype(np.float32),
    }
    high = cand[:, 2] > Z_THRESHOLD
    if kind == "pickable":
        out["pickable"] = high
    else:
        out["graspable"] = axis[:, 2] > 0
        out["placable"] = high
        out["reorientable"] = out["graspable"] & high
        out["length"] = (1 + 4 * np.linalg.norm(cand[:, :2] - init[:, :2], axis=-1)).astype(np.float32)
    assert set(out) == set(schema(kind))
    return out


def write_synthetic(
    out_dir: str | Path,
    kind: str,
    seeds: dict[str, list[int]],
    samples_per_unit: int = 32,
    targets_per_pile: int = 2,
    shard_size: int = 64,
    sleep_s: float = 0.0,
) -> Path:
    """Writes (or resumes) a synthetic dataset: per pile, a random heightmap and ``targets_per_pile`` units.

    The sample values of a unit depend only on its (pile, target), so a resumed run writes the same data.
    ``sleep_s`` pauses after each unit (lets tests kill the process mid-run).
    """
    config = {
        "generator": "learn.synthetic",
        "samples_per_unit": samples_per_unit,
        "targets_per_pile": targets_per_pile,
    }
    with DatasetWriter(out_dir, kind, config, DEFAULT_GRIPPER, CLASSES, shard_size, seeds) as writer:
        for split, split_seeds in seeds.items():
            for seed in split_seeds:
                hm_rng = np.random.default_rng([seed, 1 << 20])
                heightmap = hm_rng.uniform(0.0, 0.1, HEIGHTMAP_SHAPE).astype(np.float32)
                for t in range(targets_per_pile):
                    unit = f"pile{seed}_target{t}"
                    if writer.is_done(unit):
                        continue
                    samples = synthetic_unit(np.random.default_rng([seed, t]), kind, seed, samples_per_unit)
                    writer.write_unit(unit, split, samples, {seed: heightmap})
                    if sleep_s:
                        time.sleep(sleep_s)
    return Path(out_dir)
