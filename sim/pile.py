"""Pile generation with MuJoCo C: objects dropped one after another into a bin, settled, bin removed, re-settled.

Protocol (the original work's, made explicit): ``n_objects`` classes drawn with replacement; each object is
released at ``drop_height`` at uniform xy inside the bin and a uniform SO(3) orientation, one every
``release_interval`` seconds (objects not yet released are parked far away); after the last release the pile is
settled by the window test, the bin is removed and the pile settled again; objects that left the table are
discarded. A pile is a pure function of ``(seed, config)``; :class:`Pile` records both with the code version.
Many piles are made in parallel by a process pool (:func:`generate_piles`); :mod:`sim.pile_mjx` batches piles
of one class composition on MJX, for comparison.
"""

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from ml_collections import ConfigDict
from tqdm import tqdm

from rbcore.errors import SceneError
from rbcore.geometry import random_quat
from rbcore.process_pool import spawn_pool
from rbcore.version import code_version
from rbcore.world import PILE_CENTER_XY
from sim import objects as object_registry
from sim import scene
from sim.settle import SettleParams, WindowSettle

PARK_POSITION = np.array([20.0, 0.0, 5.0])


def default_config() -> ConfigDict:
    """The pile protocol; every field enters the pile's identity."""
    c = ConfigDict()
    c.n_objects = 8
    c.classes = tuple(object_registry.TARGET_CLASSES) + tuple(object_registry.DISTRACTOR_CLASSES)
    c.bin_center = PILE_CENTER_XY
    c.bin_size = 0.4
    c.bin_height = 0.4
    c.drop_height = 0.5
    c.drop_margin = 0.05
    c.release_interval = 0.4
    c.timestep = 0.002  # the world's timestep, so a loaded pile stays at rest
    c.max_settle_time = 4.0
    # The window test passes an object that creeps slower than its tolerance per window (a slow slide, an object
    # tipping over an edge), and a task started from such a pile sees it move: in 5 of the 200 evaluation piles made
    # without this test, the target moved > 1 cm within 2 s of a task's start. Each settle ends only when, after the
    # window test has passed, no object moves more than ``still_tol`` (m) over ``still_time`` (s); 0 s: off. With it,
    # 1 of the 200 targets moves so (an object balanced on an edge can stay still for seconds before it tips).
    c.still_time = 1.0
    c.still_tol = 0.002
    c.table_margin = 0.0
    c.min_z = -0.02
    # The original's containment rule: an object whose collision hull does not lie inside the square of this
    # half-size (m) around the bin centre once the pile has settled is removed, and the rest settled again (its
    # environment drops objects whose bounding box leaves the pile centre +- 0.25 m). Piles are simulated without the
    # robot: without the rule, objects that slid away can come to rest where the robot's base stands (14 of the
    # 200 evaluation piles), and no arm configuration is then collision-free. 0: off (objects that slid away from
    # the pile stay, up to the table's edge).
    c.keep_box = 0.25
    return c


@dataclass(frozen=True)
class Pile:
    """A settled pile.

    Attributes:
      seed: The seed it was generated from.
      classes: Class name per kept object, (n,).
      poses: (n, 7) T_world_obj of the kept objects.
      discarded: Classes of the objects that left the table (or the ``keep_box``).
      settled: Whether every kept object passed the settle test before the time limit.
      sim_time: Simulated seconds used.
      config: The pile config, as a plain dict.
      code_version: Version of the code that made it.
      engine: "mujoco" or "mjx".
    """

    seed: int
    classes: tuple[str, ...]
    poses: np.ndarray
    discarded: tuple[str, ...]
    settled: bool
    sim_time: float
    config: dict
    code_version: str
    engine: str = "mujoco"

    def to_json(self) -> dict:
        """A JSON-serialisable dict."""
        return {
            "seed": self.seed,
            "classes": list(self.classes),
            "poses": np.round(self.poses, 9).tolist(),
            "discarded": list(self.discarded),
            "settled": self.settled,
            "sim_time": self.sim_time,
            "config": self.config,
            "code_version": self.code_version,
            "engine": self.engine,
        }

    def save(self, path: Path) -> None:
        """Writes the pile as a small JSON file (atomically; processes saving the same pile at once do not clash)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=1))
        os.replace(tmp, path)

    @staticmethod
    def load(path: Path) -> "Pile":
        """Reads a pile file; raises SceneError on a missing or malformed file."""
        path = Path(path)
        try:
            raw = json.loads(path.read_text())
            return Pile(
                seed=int(raw["seed"]),
                classes=tuple(raw["classes"]),
                poses=np.asarray(raw["poses"], dtype=float).reshape(-1, 7),
                discarded=tuple(raw["discarded"]),
                settled=bool(raw["settled"]),
                sim_time=float(raw["sim_time"]),
                config=dict(raw["config"]),
                code_version=str(raw["code_version"]),
                engine=str(raw.get("engine", "mujoco")),
            )
        except FileNotFoundError as e:
            raise SceneError(f"pile file not found: {path}") from e
        except (ValueError, KeyError, TypeError) as e:
            raise SceneError(f"malformed pile file {path}: {e}") from e


@dataclass(frozen=True)
class DropPlan:
    """The random draws of one pile: classes (n,), release poses (n, 7)."""

    classes: tuple[str, ...]
    release_poses: np.ndarray


def config_dict(config: ConfigDict) -> dict:
    """The config as plain JSON types (tuples become lists)."""
    return json.loads(config.to_json())


def validate_config(c: ConfigDict) -> None:
    """Raises SceneError for a pile config that cannot work."""
    known = object_registry.registered()
    for name in c.classes:
        if name not in known:
            raise SceneError(f"pile config names unknown class {name!r}; registered: {', '.join(known)}")
    if c.n_objects < 1:
        raise SceneError(f"n_objects must be >= 1, got {c.n_objects}")
    if c.bin_size <= 2 * c.drop_margin:
        raise SceneError(f"bin_size {c.bin_size} leaves no room inside a drop margin of {c.drop_margin}")
    if c.timestep <= 0 or c.release_interval <= 0:
        raise SceneError("timestep and release_interval must be positive")
    if c.get("still_time", 0.0) < 0 or c.get("still_tol", 1.0) <= 0:
        raise SceneError(f"still_time must be >= 0 and still_tol > 0, got {c.still_time} and {c.still_tol}")


def draw(seed: int, c: ConfigDict) -> DropPlan:
    """The pile's random draws from ``np.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    classes = tuple(str(x) for x in rng.choice(np.array(c.classes), size=c.n_objects, replace=True))
    half = c.bin_size / 2 - c.drop_margin
    xy = np.asarray(c.bin_center) + rng.uniform(-half, half, size=(c.n_objects, 2))
    quats = random_quat(rng, c.n_objects)
    z = np.full((c.n_objects, 1), c.drop_height)
    return DropPlan(classes=classes, release_poses=np.concatenate([xy, z, quats], axis=1))


def parked_poses(n: int) -> np.ndarray:
    """Far-away, mutually separated poses (n, 7) for objects not yet released."""
    poses = np.zeros((n, 7))
    poses[:, :3] = PARK_POSITION + np.arange(n)[:, None] * np.array([1.0, 0.0, 0.0])
    poses[:, 3] = 1.0
    return poses


def build_pile_world(
    classes: Sequence[str], c: ConfigDict, with_bin: bool = True, visuals: bool = True, table_type: str = "box"
) -> scene.World:
    """Table (+ bin) and parked objects, no robot, at the pile timestep (see ``table_type`` in sim.scene)."""
    wc = scene.default_config()
    wc.timestep = c.timestep
    wc.table_type = table_type
    spec = scene.new_world_spec(wc, gripper=None)
    bins = scene.add_bin(spec, c.bin_center, c.bin_size, c.bin_height, wc.friction) if with_bin else []
    slots = [scene.ObjectSlot(name, pose) for name, pose in zip(classes, parked_poses(len(classes)), strict=True)]
    scene.add_objects(spec, slots, gripper=None, visuals=visuals)
    return scene.compile_world(spec, slots, gripper=None, bin_names=bins)


def on_table(poses: np.ndarray, c: ConfigDict) -> np.ndarray:
    """Which poses (n, 7) are still on the table top, (n,) bool."""
    wc = scene.default_config()
    tx, ty = wc.table_center
    hx, hy, _ = wc.table_half_size
    inside = (np.abs(poses[:, 0] - tx) < hx - c.table_margin) & (np.abs(poses[:, 1] - ty) < hy - c.table_margin)
    return inside & (poses[:, 2] > c.min_z)


def in_keep_box(classes: Sequence[str], poses: np.ndarray, c: ConfigDict) -> np.ndarray:
    """Which objects' collision hulls lie inside the ``keep_box`` square around the bin centre, (n,) bool (all
    True when the box is off)."""
    from rbcore.geometry import rotate

    half = float(c.get("keep_box", 0.0))
    if half <= 0:
        return np.ones(len(classes), bool)
    center = np.asarray(c.bin_center, float)
    out = np.zeros(len(classes), bool)
    for i, (name, pose) in enumerate(zip(classes, np.asarray(poses), strict=True)):
        v = object_registry.load(name).hull_vertices()
        xy = (rotate(np.broadcast_to(pose[3:], (len(v), 4)), v) + pose[:3])[:, :2]
        out[i] = bool(np.all(np.abs(xy - center) <= half))
    return out


def _settle(world: scene.World, d: mujoco.MjData, c: ConfigDict, params: SettleParams) -> bool:
    """Steps until every object passes the window test and then stays still (``still_time``, ``still_tol``), or
    until ``max_settle_time``; returns whether it settled."""
    m = world.model
    steps = max(1, round(params.window / c.timestep))
    still_time = float(c.get("still_time", 0.0))
    still_steps = max(1, round(still_time / c.timestep))
    tracker = WindowSettle(world.n_objects, params)
    t_end = d.time + c.max_settle_time
    while d.time < t_end:
        mujoco.mj_step(m, d, nstep=steps)
        if not tracker.update(world.object_poses(d)).all():
            continue
        if still_time <= 0:
            return True
        before = world.object_poses(d)[:, :3]
        mujoco.mj_step(m, d, nstep=still_steps)
        if np.linalg.norm(world.object_poses(d)[:, :3] - before, axis=1).max() <= c.still_tol:
            return True
        tracker = WindowSettle(world.n_objects, params)  # something crept: the window test starts over
    return False


def simulate_pile(seed: int, config: ConfigDict | None = None) -> Pile:
    """Generates one pile with MuJoCo C (single thread), deterministically from ``(seed, config)``."""
    c = config or default_config()
    validate_config(c)
    plan = draw(seed, c)
    world = build_pile_world(plan.classes, c, visuals=False)
    m = world.model
    d = mujoco.MjData(m)
    n = world.n_objects
    poses = parked_poses(n)
    world.set_object_poses(d, poses)
    release_steps = max(1, round(c.release_interval / c.timestep))
    params = SettleParams()
    for i in range(n):
        poses = world.object_poses(d)
        poses[i] = plan.release_poses[i]
        world.set_object_poses(d, poses)
        # The objects still to come stay parked.
        parked = parked_poses(n)[i + 1 :]
        qadr = world.object_qpos_adr[i + 1 :, None] + np.arange(7)
        vadr = world.object_dof_adr[i + 1 :, None] + np.arange(6)
        for _ in range(release_steps):
            mujoco.mj_step(m, d)
            d.qpos[qadr] = parked
            d.qvel[vadr] = 0.0
    settled_bin = _settle(world, d, c, params)
    scene.set_geoms_enabled(m, world.bin_geoms, False)
    settled = _settle(world, d, c, params) and settled_bin
    final = world.object_poses(d)
    if not np.isfinite(final).all():
        raise SceneError(f"pile seed {seed}: the simulation diverged (NaN poses)")
    keep = on_table(final, c)
    classes, discarded = plan.classes, tuple(cls for cls, k in zip(plan.classes, keep, strict=True) if not k)
    classes, final = tuple(cls for cls, k in zip(classes, keep, strict=True) if k), final[keep]
    boxed = in_keep_box(classes, final, c)
    if not boxed.all():
        # The objects outside the box are removed; what they held up settles again, in a world without them.
        discarded += tuple(cls for cls, b in zip(classes, boxed, strict=True) if not b)
        classes, final = tuple(cls for cls, b in zip(classes, boxed, strict=True) if b), final[boxed]
        world = build_pile_world(classes, c, with_bin=False, visuals=False)
        t, d = d.time, mujoco.MjData(world.model)
        world.set_object_poses(d, final)
        d.time = t
        settled = _settle(world, d, c, params) and settled
        final = world.object_poses(d)
        keep = on_table(final, c)
        discarded += tuple(cls for cls, k in zip(classes, keep, strict=True) if not k)
        classes, final = tuple(cls for cls, k in zip(classes, keep, strict=True) if k), final[keep]
    return Pile(
        seed=int(seed),
        classes=classes,
        poses=final,
        discarded=discarded,
        settled=bool(settled),
        sim_time=float(d.time),
        config=config_dict(c),
        code_version=code_version(),
    )


def _worker(args: tuple[int, str, Path | None]) -> Pile:
    seed, config_json, out = args
    pile = simulate_pile(seed, ConfigDict(json.loads(config_json)))
    if out is not None:
        pile.save(out)
    return pile


def generate_piles(
    seeds: Sequence[int],
    config: ConfigDict | None = None,
    out_paths: Sequence[Path] | None = None,
    workers: int | None = None,
    progress: bool = True,
    desc: str = "piles",
) -> list[Pile]:
    """Generates piles for ``seeds`` in a process pool (one MuJoCo C simulation per process at a time).

    Args:
      seeds: Pile seeds.
      config: Pile config (default: :func:`default_config`).
      out_paths: Optional file per seed; each pile is written as soon as it is done.
      workers: Processes (default: all cores).
      progress: Show a progress bar.
      desc: Progress bar label.

    Returns:
      The piles, in the order of ``seeds``.
    """
    c = config or default_config()
    validate_config(c)
    cj = c.to_json()
    outs = list(out_paths) if out_paths is not None else [None] * len(seeds)
    jobs = [(int(s), cj, o) for s, o in zip(seeds, outs, strict=True)]
    workers = workers or os.cpu_count() or 1
    bar = tqdm(total=len(jobs), desc=desc, unit="pile", disable=not progress)
    if workers == 1:
        piles = []
        for job in jobs:
            piles.append(_worker(job))
            bar.update()
    else:
        with spawn_pool(workers) as pool:
            piles = []
            for pile in pool.map(_worker, jobs, chunksize=1):
                piles.append(pile)
                bar.update()
    bar.close()
    return piles
