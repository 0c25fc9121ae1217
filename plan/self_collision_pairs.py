"""Robot self-collision pairs of the planning model, derived by sampling and cached per gripper and collision model.

MuJoCo's contype/conaffinity bits cannot express which robot geoms may touch each other, so the planning model
(:mod:`plan.planning_scene`) tests robot self-collision through explicit ``<pair>`` elements, one per geom pair
kept by :func:`derive_self_collision`: from ``n_samples`` uniform random configurations, a pair is excluded if its
bodies are consecutive Panda links (joined by a joint: their capsules, and their hulls, overlap around the joint),
if it is in contact in (almost) every sample (``always_fraction``), or if it never comes within ``near_distance``
in any sample. Pairs on one rigid body (link7, flange and gripper are one weld body) are never tested. The
derivation is made per gripper and robot collision model (:mod:`sim.collision_models`; the pairs are of that
model's geoms) and cached in ``assets/panda/self_collision_<gripper>.json`` (capsules) and
``self_collision_<gripper>_<model>.json`` (the others), written by ``python -m plan.self_collision_pairs``; without
the file it runs at start-up (deterministic: the file only saves start-up time).
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from rbcore.paths import panda_dir
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, CollisionModel
from sim.grippers import DEFAULT_GRIPPER, GRIPPERS, GripperSpec
from sim.robot import GRIPPER_PREFIX, JOINT_LIMITS, N_JOINTS, joint_qpos_adr, robot_spec

_CAPSULES = COLLISION_MODELS[DEFAULT_COLLISION_MODEL]


def self_collision_path(gripper: GripperSpec, collision: CollisionModel = _CAPSULES) -> Path:
    """The cached self-collision derivation of a gripper and collision model: ``assets/panda/self_collision_<gripper>
    .json`` for the capsules (the name it had before there were other models), ``..._<gripper>_<model>.json`` else."""
    suffix = "" if collision.name == "capsules" else f"_{collision.name}"
    return panda_dir() / f"self_collision_{gripper.name}{suffix}.json"


@dataclass(frozen=True)
class SelfCollision:
    """Robot self-collision pairs derived by sampling.

    Attributes:
      gripper: Gripper name.
      collision: Robot collision model name (:mod:`sim.collision_models`).
      kept: Geom-name pairs tested for self-collision.
      adjacent: Excluded: geoms of consecutive Panda links.
      always: Excluded: in contact in at least ``always_fraction`` of the samples.
      never: Excluded: never within ``near_distance`` in any sample.
      hit_fraction: Fraction of samples in contact, per kept pair (same order as ``kept``).
      n_samples, seed, near_distance, always_fraction: The derivation's parameters.
    """

    gripper: str
    collision: str
    kept: tuple[tuple[str, str], ...]
    adjacent: tuple[tuple[str, str], ...]
    always: tuple[tuple[str, str], ...]
    never: tuple[tuple[str, str], ...]
    hit_fraction: tuple[float, ...]
    n_samples: int
    seed: int
    near_distance: float
    always_fraction: float

    def to_json(self) -> dict:
        """A JSON-serialisable dict."""
        return {
            "gripper": self.gripper,
            "collision": self.collision,
            "generated_by": "plan.self_collision_pairs.derive_self_collision (python -m plan.self_collision_pairs)",
            "n_samples": self.n_samples,
            "seed": self.seed,
            "near_distance": self.near_distance,
            "always_fraction": self.always_fraction,
            "kept": [[a, b, round(f, 5)] for (a, b), f in zip(self.kept, self.hit_fraction, strict=True)],
            "adjacent": [list(p) for p in self.adjacent],
            "always": [list(p) for p in self.always],
            "never": [list(p) for p in self.never],
        }

    @staticmethod
    def from_json(raw: dict) -> SelfCollision:
        """Inverse of :meth:`to_json`."""
        return SelfCollision(
            gripper=raw["gripper"],
            collision=raw["collision"],
            kept=tuple((a, b) for a, b, _ in raw["kept"]),
            adjacent=tuple(tuple(p) for p in raw["adjacent"]),
            always=tuple(tuple(p) for p in raw["always"]),
            never=tuple(tuple(p) for p in raw["never"]),
            hit_fraction=tuple(float(f) for _, _, f in raw["kept"]),
            n_samples=int(raw["n_samples"]),
            seed=int(raw["seed"]),
            near_distance=float(raw["near_distance"]),
            always_fraction=float(raw["always_fraction"]),
        )


def is_robot_geom(name: str) -> bool:
    """Whether a planning-model geom belongs to the robot (the Panda or its gripper)."""
    return name.startswith(("panda/", GRIPPER_PREFIX))


def is_gripper_geom(name: str) -> bool:
    """Whether a planning-model geom belongs to the gripper (not to the Panda's links or a held object)."""
    return name.startswith(GRIPPER_PREFIX)


def gripper_target_contacts(geom: np.ndarray, is_gripper: np.ndarray, is_target: np.ndarray) -> np.ndarray:
    """(n,) which contacts of geom-id pairs ``geom`` (n, 2) join a gripper geom and a target geom, either way round
    (``is_gripper`` / ``is_target``: (ngeom,) masks): the suction cup's contact, which neither planning at the end
    of an approach nor execution counts as a collision."""
    a, b = geom[:, 0], geom[:, 1]
    return (is_gripper[a] & is_target[b]) | (is_gripper[b] & is_target[a])


def derive_self_collision(
    gripper: GripperSpec = GRIPPERS[DEFAULT_GRIPPER],
    collision: CollisionModel = _CAPSULES,
    n_samples: int = 20_000,
    seed: int = 0,
    near_distance: float = 0.02,
    always_fraction: float = 0.99,
) -> SelfCollision:
    """Classifies the robot's geom pairs by sampling uniform random configurations (see the module docstring).

    Args:
      gripper: Gripper variant.
      collision: Robot collision model.
      n_samples: Number of configurations.
      seed: Seed of the ``np.random.Generator`` drawing them.
      near_distance: A pair that never comes closer than this (m) is excluded as "never".
      always_fraction: A pair in contact in at least this fraction of samples is excluded as "always".
    """
    spec = robot_spec(gripper, collision)
    for g in spec.geoms:
        if g.contype or g.conaffinity:
            g.contype, g.conaffinity = 1, 1
    m = spec.compile()
    d = mujoco.MjData(m)
    # Parent filtering off, so that consecutive links are measured too (they are excluded by name below).
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    m.geom_margin[:] = near_distance
    adr = joint_qpos_adr(m)
    rng = np.random.default_rng(seed)
    qs = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n_samples, N_JOINTS))
    hit = np.zeros((m.ngeom, m.ngeom), dtype=np.int64)
    near = np.zeros((m.ngeom, m.ngeom), dtype=np.int64)
    for q in qs:
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        n = d.ncon
        if n == 0:
            continue
        g = np.sort(d.contact.geom[:n], axis=1)
        dist = d.contact.dist[:n]
        near_pairs = np.unique(g, axis=0)
        near[near_pairs[:, 0], near_pairs[:, 1]] += 1
        hit_pairs = np.unique(g[dist < 0], axis=0)
        if len(hit_pairs):
            hit[hit_pairs[:, 0], hit_pairs[:, 1]] += 1
    names = [m.geom(i).name for i in range(m.ngeom)]
    body_names = [m.body(m.geom_bodyid[i]).name for i in range(m.ngeom)]
    links = {f"panda/link{i}": i for i in range(N_JOINTS + 1)}
    kept, adjacent, always, never, frac = [], [], [], [], []
    candidates = [i for i in range(m.ngeom) if m.geom_contype[i] and is_robot_geom(names[i])]
    for a, b in itertools.combinations(candidates, 2):
        if m.body_weldid[m.geom_bodyid[a]] == m.body_weldid[m.geom_bodyid[b]]:
            continue
        pair = (names[a], names[b])
        la, lb = links.get(body_names[a]), links.get(body_names[b])
        if la is not None and lb is not None and abs(la - lb) == 1:
            adjacent.append(pair)
        elif hit[a, b] >= always_fraction * n_samples:
            always.append(pair)
        elif near[a, b] == 0:
            never.append(pair)
        else:
            kept.append(pair)
            frac.append(float(hit[a, b]) / n_samples)
    return SelfCollision(
        gripper=gripper.name,
        collision=collision.name,
        kept=tuple(kept),
        adjacent=tuple(adjacent),
        always=tuple(always),
        never=tuple(never),
        hit_fraction=tuple(frac),
        n_samples=n_samples,
        seed=seed,
        near_distance=near_distance,
        always_fraction=always_fraction,
    )


@functools.lru_cache(maxsize=8)
def self_collision(
    gripper: GripperSpec = GRIPPERS[DEFAULT_GRIPPER], collision: CollisionModel = _CAPSULES
) -> SelfCollision:
    """The self-collision pairs of a gripper and collision model: from the cached JSON if present, else derived now
    (cached)."""
    path = self_collision_path(gripper, collision)
    if path.is_file():
        return SelfCollision.from_json(json.loads(path.read_text()))
    return derive_self_collision(gripper, collision)


def write_self_collision_files(
    grippers: Sequence[GripperSpec] = tuple(GRIPPERS.values()),
    collisions: Sequence[CollisionModel] = tuple(COLLISION_MODELS.values()),
) -> list[Path]:
    """Derives and writes :func:`self_collision_path` per gripper and collision model; returns the paths."""
    paths = []
    for g in grippers:
        for c in collisions:
            path = self_collision_path(g, c)
            path.write_text(json.dumps(derive_self_collision(g, c).to_json(), indent=1) + "\n")
            paths.append(path)
    self_collision.cache_clear()
    return paths


def main() -> None:
    """Writes the self-collision files (``python -m plan.self_collision_pairs``)."""
    for path in write_self_collision_files():
        print(path)


if __name__ == "__main__":
    main()
