"""The object registry: one :class:`ObjectClass` per folder ``<objects_dir>/<id>/``.

Each folder holds ``object.xml`` (a standalone MJCF body without a joint), ``visual.stl``, ``hull_XX.stl``,
``points.npy`` and ``meta.json``. All geometry is in the object frame: origin at the centre of mass, axes the
mesh's native axes (YCB native frames stand the object upright on z ~ 0; the drill lies on its side).

This module is light (numpy, json, mujoco); the pipeline (trimesh, coacd) lives in :mod:`sim.assets_build` and its
step modules (``sim/assets_*.py``).
"""

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np

from rbcore.errors import AssetError, unknown
from rbcore.paths import objects_dir


class YcbSpec(NamedTuple):
    """Build-time facts about one YCB class.

    Attributes:
      mass: Mass in kg (public YCB data).
      is_target: Whether the class is one of the six reorientation targets (else a distractor).
      rgba: (4,) colour of the visual geom.
      upright_quat: (4,) wxyz orientation, in the world, of the object frame in its canonical upright pose.
    """

    mass: float
    is_target: bool
    rgba: tuple[float, float, float, float]
    upright_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


# The single table of YCB classes used by the project (masses in kg, public YCB data; wood block 0.729 kg).
YCB_CLASSES: dict[str, YcbSpec] = {
    "003_cracker_box": YcbSpec(0.411, True, (0.80, 0.20, 0.15, 1.0)),
    "004_sugar_box": YcbSpec(0.514, True, (0.95, 0.85, 0.35, 1.0)),
    "006_mustard_bottle": YcbSpec(0.603, True, (0.95, 0.75, 0.05, 1.0)),
    "019_pitcher_base": YcbSpec(0.178, True, (0.20, 0.40, 0.80, 1.0)),
    "021_bleach_cleanser": YcbSpec(1.131, True, (0.90, 0.90, 0.95, 1.0)),
    "035_power_drill": YcbSpec(0.895, True, (0.15, 0.55, 0.55, 1.0)),
    "036_wood_block": YcbSpec(0.729, False, (0.75, 0.60, 0.40, 1.0)),
}

TARGET_CLASSES: tuple[str, ...] = tuple(n for n, s in YCB_CLASSES.items() if s.is_target)
DISTRACTOR_CLASSES: tuple[str, ...] = tuple(n for n, s in YCB_CLASSES.items() if not s.is_target)

MJCF_NAME = "object.xml"
META_NAME = "meta.json"
VISUAL_NAME = "visual.stl"
POINTS_NAME = "points.npy"


def hull_name(i: int) -> str:
    """File name of collision hull ``i``."""
    return f"hull_{i:02d}.stl"


@dataclass(frozen=True)
class ObjectClass:
    """One registered object class (read from its ``meta.json``).

    Attributes:
      name: Class id, e.g. ``"003_cracker_box"``; also the MJCF body name and the geom-name prefix.
      dir: Folder holding the class's files.
      mjcf_path: Standalone MJCF (``object.xml``): one body, explicit inertial, no joint.
      visual_path: Visual mesh (binary STL) in the object frame.
      hull_paths: Convex collision hulls (binary STL) in the object frame.
      mass: Mass (kg).
      inertia: (6,) full inertia about the centre of mass, [ixx, iyy, izz, ixy, ixz, iyz] (kg m^2).
      upright_quat: (4,) wxyz orientation of the object frame in its canonical upright pose.
      aabb_min: (3,) lower corner of the axis-aligned box of the visual mesh in the object frame (m).
      aabb_max: (3,) upper corner (m).
      extents: (3,) oriented-box extents, sorted descending (m).
      longest_extent: Largest oriented-box extent (m).
      is_target: Whether the class is a reorientation target (False for distractors and user meshes).
      meta: The parsed ``meta.json``.
    """

    name: str
    dir: Path
    mjcf_path: Path
    visual_path: Path
    hull_paths: tuple[Path, ...]
    mass: float
    inertia: np.ndarray
    upright_quat: np.ndarray
    aabb_min: np.ndarray
    aabb_max: np.ndarray
    extents: np.ndarray
    longest_extent: float
    is_target: bool
    meta: dict[str, Any] = field(repr=False, compare=False)

    def points(self) -> np.ndarray:
        """Surface samples for the ADD-S metric, (n, 3) float32 in the object frame (cached)."""
        return _load_points(self.dir / POINTS_NAME)

    def hull_vertices(self) -> np.ndarray:
        """All collision-hull vertices, (v, 3) float64 in the object frame (cached, read-only)."""
        return _load_hull_vertices(tuple(self.hull_paths))

    def load_spec(self) -> mujoco.MjSpec:
        """A fresh ``mujoco.MjSpec`` of ``object.xml`` with absolute mesh paths.

        Mesh file paths are made absolute, so the spec can be attached into a world spec built from any
        directory (mujoco 4.0.1)::

            obj = load("003_cracker_box").load_spec()
            world = mujoco.MjSpec()
            frame = world.worldbody.add_frame(pos=[0.5, 0.0, 0.1])
            body = frame.attach_body(obj.body("003_cracker_box"), "p0/", "")
            body.add_freejoint()
            model = world.compile()

        Every element is then prefixed (body ``p0/003_cracker_box``, geoms ``p0/003_cracker_box/hull_00``,
        ...). ``world.attach(obj, prefix="p0/", frame=frame)`` attaches the whole spec the same way.

        Returns:
          The parsed spec; each call returns a new, independent spec.
        """
        try:
            spec = mujoco.MjSpec.from_file(str(self.mjcf_path))
        except Exception as exc:
            raise AssetError(f"{self.mjcf_path} does not load ({exc}); rerun `rb assets build`") from exc
        for mesh in spec.meshes:
            mesh.file = str((self.dir / mesh.file).resolve())
        spec.meshdir = ""
        return spec


@functools.lru_cache(maxsize=64)
def _load_hull_vertices(paths: tuple[Path, ...]) -> np.ndarray:
    import trimesh  # only the few callers that need hull geometry pay for trimesh

    v = np.concatenate([np.asarray(trimesh.load_mesh(str(p)).vertices, dtype=float) for p in paths])
    v.setflags(write=False)
    return v


def _load_points(path: Path) -> np.ndarray:
    """Loads a points.npy file once; the cached array is read-only."""
    pts = np.load(path)
    pts.setflags(write=False)
    return pts


def registered(root: Path | None = None) -> tuple[str, ...]:
    """Names of all class folders (those holding a ``meta.json``) under ``root``, sorted.

    Args:
      root: Objects folder; defaults to :func:`rbcore.paths.objects_dir` (honours ``$RB_ASSETS``).
    """
    root = objects_dir() if root is None else Path(root)
    if not root.is_dir():
        return ()
    return tuple(
        sorted(
            p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / META_NAME).is_file()
        )
    )


def load(name: str, root: Path | None = None) -> ObjectClass:
    """Loads the registered class ``name`` (cached per folder).

    Args:
      name: Class id, e.g. ``"035_power_drill"``.
      root: Objects folder; defaults to :func:`rbcore.paths.objects_dir` (honours ``$RB_ASSETS``).

    Raises:
      AssetError: ``name`` is not registered (the message lists the known names), or its folder is broken.
    """
    root = (objects_dir() if root is None else Path(root)).resolve()
    folder = root / name
    if not (folder / META_NAME).is_file():
        raise AssetError(unknown("object class", name, registered(root)))
    meta_path = folder / META_NAME
    st = meta_path.stat()
    return _load_cached(folder, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=256)
def _load_cached(folder: Path, mtime_ns: int, size: int) -> ObjectClass:
    """Parses and checks a class folder; keyed on meta.json's stat so rebuilt classes are reloaded."""
    del mtime_ns, size
    name = folder.name
    try:
        meta = json.loads((folder / META_NAME).read_text())
        hull_paths = tuple(folder / hull_name(i) for i in range(int(meta["n_hulls"])))
        needed = (folder / MJCF_NAME, folder / VISUAL_NAME, folder / POINTS_NAME, *hull_paths)
        missing = [p.name for p in needed if not p.is_file()]
        if missing:
            raise AssetError(f"missing files: {', '.join(missing)}")
        if meta["name"] != name:
            raise AssetError(f"meta.json names {meta['name']!r}")
        obj = ObjectClass(
            name=name,
            dir=folder,
            mjcf_path=folder / MJCF_NAME,
            visual_path=folder / VISUAL_NAME,
            hull_paths=hull_paths,
            mass=float(meta["mass"]),
            inertia=np.asarray(meta["inertia"], dtype=float),
            upright_quat=np.asarray(meta["upright_quat"], dtype=float),
            aabb_min=np.asarray(meta["aabb_min"], dtype=float),
            aabb_max=np.asarray(meta["aabb_max"], dtype=float),
            extents=np.asarray(meta["extents"], dtype=float),
            longest_extent=float(meta["longest_extent"]),
            is_target=bool(meta["is_target"]),
            meta=meta,
        )
    except (AssetError, KeyError, TypeError, ValueError, OSError) as exc:
        raise AssetError(f"object class {name!r} in {folder} is broken ({exc}); rerun `rb assets build`") from exc
    return obj
