"""The Panda's link collision hulls (the ``meshes`` collision model): their asset build and their use in a spec.

The original ReorientBot planned in pybullet with the Panda's collision meshes that ship with the ``pybullet``
package (``pybullet_data/franka_panda/meshes/collision/link0..7.obj``: Franka's franka_ros meshes, Apache-2.0).
Our ``panda.xml`` collides as conservative capsules instead, larger than the links. :func:`build` (``rb assets
panda-collision``) turns those meshes into one convex hull per link under ``assets/panda/collision/`` (MuJoCo
collides a mesh geom as its convex hull anyway; the meshes are nearly convex already, see ``meta.json``'s fill
ratios), decimated to at most ``max_faces`` faces, with the source, its version, checksums and the licence beside
them. The files are committed, so that only the build needs pybullet (``pip install -e ".[assets]"``).

:func:`use_link_hulls` swaps the capsules of a parsed ``panda.xml`` for those hulls. The URDF's link frames are the
modified-DH frames ``panda.xml`` places its bodies at (the build records the URDF's joint origins; a test compares
them with the bodies), so each hull goes into its link's body untransformed. The capsules stay in the body as
mass carriers without collision bits, so that the links' masses and inertias, and with them the arm's dynamics,
are the same under either collision model.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import trimesh

from rbcore.errors import AssetError
from rbcore.paths import panda_dir
from sim import assets_files, assets_mesh

SOURCE_PACKAGE = "pybullet"
SOURCE_DIR = "franka_panda"  # inside pybullet_data
SOURCE_LICENCE = "Apache-2.0"
SOURCE_ORIGIN = "Franka Emika's franka_ros (franka_description) collision meshes, as shipped in pybullet_data"
LINKS = tuple(f"link{i}" for i in range(8))
MAX_HULL_FACES = 320  # per hull; link6's hull (516 faces) is the only one above it
META_FILE = "meta.json"
LICENCE_FILE = "LICENSE.txt"
README_FILE = "README.md"
INERTIA_GROUP = 5  # the capsules' geom group under the meshes model: never rendered, never colliding
HULL_RGBA = (0.95, 0.95, 0.95, 1.0)


def collision_dir() -> Path:
    """Where the hulls live: ``assets/panda/collision/``."""
    return panda_dir() / "collision"


def hull_file(link: str) -> str:
    """File name of a link's hull, e.g. ``link6.stl``."""
    return f"{link}.stl"


def hull_geom(link: str) -> str:
    """Name of a link's hull geom in ``panda.xml``'s namespace (``panda/link6_hull`` once attached)."""
    return f"{link}_hull"


def source_dir(what: str = "the Panda's collision hulls", shipped: Path | None = None) -> Path:
    """``pybullet_data/franka_panda`` of the installed pybullet; AssetError saying how to install it if missing.

    ``what`` is being built from it and ``shipped`` (default :func:`collision_dir`) holds its built files, for
    that message.
    """
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        raise AssetError(
            f"building {what} needs the pybullet package (its pybullet_data holds the meshes): "
            'pip install -e ".[assets]" (or pip install pybullet); the built files are shipped in '
            f"{collision_dir() if shipped is None else shipped}, so only a rebuild needs it"
        )
    path = Path(next(iter(spec.submodule_search_locations))) / SOURCE_DIR
    if not (path / "meshes" / "collision").is_dir():
        raise AssetError(f"pybullet_data has no {SOURCE_DIR}/meshes/collision (looked in {path})")
    return path


@dataclass(frozen=True)
class LinkHull:
    """One link's hull as built.

    Attributes:
      link: ``link0`` .. ``link7``.
      stl: The hull's binary STL bytes (link frame, metres).
      stats: What meta.json records of it (face counts, volumes, the decimation's deviation, bounds).
    """

    link: str
    stl: bytes
    stats: dict[str, Any]


def _outside(hull: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """How far (m) each point lies outside a convex hull along its worst face plane (<= 0 inside)."""
    n = hull.face_normals
    offsets = np.einsum("ij,ij->i", n, hull.triangles[:, 0])
    return np.max(points @ n.T - offsets, axis=1)


def _r(x: float) -> float:
    return float(f"{float(x) + 0.0:.6g}")


def link_hull(link: str, mesh_path: Path, max_faces: int, note: Callable[[str], None]) -> LinkHull:
    """The convex hull of a link's collision mesh, decimated to at most ``max_faces`` faces and re-hulled."""
    mesh = assets_mesh.load_mesh(mesh_path)
    assets_mesh.clean(mesh, note)
    hull = mesh.convex_hull
    out = hull
    if len(hull.faces) > max_faces:
        out = assets_mesh.decimate(hull, max_faces, note).convex_hull
    stats: dict[str, Any] = {
        "mesh_faces": len(mesh.faces),
        "mesh_watertight": bool(mesh.is_watertight),
        "mesh_volume_cm3": _r(mesh.volume * 1e6),
        "hull_volume_cm3": _r(hull.volume * 1e6),
        # mesh / hull volume: how much a single hull over-covers the link (1 = the mesh is convex)
        "fill_ratio": _r(mesh.volume / hull.volume),
        "hull_faces": len(hull.faces),
        "faces": len(out.faces),
        "vertices": len(out.vertices),
        # the decimation's deviation: the full hull's vertices outside the written one, and the reverse (m)
        "shrink_max_m": _r(max(float(_outside(out, hull.vertices).max()), 0.0)),
        "grow_max_m": _r(max(float(_outside(hull, out.vertices).max()), 0.0)),
        "bounds_m": [[_r(x) for x in row] for row in out.bounds],
    }
    return LinkHull(link, assets_files.stl_bytes(out), stats)


def urdf_joint_origins(urdf: Path) -> dict[str, dict[str, list[float]]]:
    """``{child link: {"xyz": [...], "rpy": [...]}}`` of the URDF's joints into ``panda_link1`` .. ``panda_link8``."""
    root = ET.parse(urdf).getroot()
    out = {}
    for joint in root.iter("joint"):
        child = joint.find("child")
        origin = joint.find("origin")
        if child is None or origin is None:
            continue
        name = child.get("link", "")
        if name.startswith("panda_link"):
            out[name.removeprefix("panda_")] = {
                k: [float(x) for x in origin.get(k, "0 0 0").split()] for k in ("xyz", "rpy")
            }
    return dict(sorted(out.items()))


def _readme(meta: dict[str, Any]) -> str:
    rows = "\n".join(
        f"| {link} | {s['mesh_faces']} | {s['fill_ratio']:.3f} | {s['faces']} | {s['vertices']} | "
        f"{1000 * s['shrink_max_m']:.2f} / {1000 * s['grow_max_m']:.2f} |"
        for link, s in meta["links"].items()
    )
    src = meta["source"]
    return f"""# assets/panda/collision/ (generated by `rb assets panda-collision`; do not edit)

One convex hull per Panda link, in the link's frame (metres), for the `meshes` robot collision model
(`sim.collision_models`, `sim.panda_collision`).

Source: {src["origin"]}: `{src["files"]}` of the PyPI package **{src["package"]} {src["version"]}**. Licence
**{src["licence"]}** (`{LICENCE_FILE}` here is the copy shipped beside the meshes). Modified: each mesh was
replaced by its convex hull, decimated to at most {meta["max_faces"]} faces (quadric edge collapse) and hulled
again where it had more, and written as binary STL. Checksums of the sources and of these files: `{META_FILE}`.

| link | mesh faces | mesh / hull volume | hull faces | vertices | decimation: shrink / grow, mm |
|---|---|---|---|---|---|
{rows}
"""


def build(out_dir: Path | None = None, max_faces: int = MAX_HULL_FACES, log: Callable[[str], None] = print) -> dict:
    """Builds the hulls from the installed pybullet_data into ``out_dir`` (default :func:`collision_dir`).

    Writes ``link0.stl`` .. ``link7.stl``, ``meta.json``, ``LICENSE.txt`` and ``README.md``; the same source and
    ``max_faces`` give byte-identical files. Returns the meta dict.

    Raises:
      AssetError: pybullet is not installed, or a mesh cannot be read.
    """
    src = source_dir()
    out = collision_dir() if out_dir is None else Path(out_dir)
    hulls = []
    for link in LINKS:
        lines: list[str] = []
        hulls.append(link_hull(link, src / "meshes" / "collision" / f"{link}.obj", max_faces, lines.append))
        log(f"{link}: " + "; ".join(lines) + f"; hull {hulls[-1].stats['faces']} faces")
    licence = (src / LICENCE_FILE).read_bytes()
    urdf = src / "panda.urdf"
    meshes = src / "meshes" / "collision"
    meta = {
        "generated_by": "rb assets panda-collision (sim.panda_collision.build)",
        "source": {
            "package": SOURCE_PACKAGE,
            "version": importlib.metadata.version(SOURCE_PACKAGE),
            "origin": SOURCE_ORIGIN,
            "files": f"pybullet_data/{SOURCE_DIR}/meshes/collision/link0..7.obj",
            "licence": SOURCE_LICENCE,
            "licence_file": f"pybullet_data/{SOURCE_DIR}/{LICENCE_FILE}",
            "sha256": {
                **{f"{h.link}.obj": _sha256((meshes / f"{h.link}.obj").read_bytes()) for h in hulls},
                "panda.urdf": _sha256(urdf.read_bytes()),
                LICENCE_FILE: _sha256(licence),
            },
        },
        "max_faces": max_faces,
        "urdf_joint_origins": urdf_joint_origins(urdf),
        "links": {h.link: h.stats for h in hulls},
        "sha256": {hull_file(h.link): _sha256(h.stl) for h in hulls},
    }
    files = {hull_file(h.link): h.stl for h in hulls}
    write_folder(out, files, licence, {META_FILE: meta}, _readme(meta), log)
    return meta


def write_folder(
    out: Path,
    meshes: dict[str, bytes],
    licence: bytes,
    meta: dict[str, dict[str, Any]],
    readme: str,
    log: Callable[[str], None],
) -> None:
    """Writes a built mesh folder: the mesh files, the source's licence, the metadata (file name -> JSON) and the
    README; logs the count and size."""
    files = dict(meshes)
    files[LICENCE_FILE] = licence
    files |= {name: (json.dumps(m, indent=1) + "\n").encode() for name, m in meta.items()}
    files[README_FILE] = readme.encode()
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (out / name).write_bytes(data)
    log(f"wrote {len(files)} files ({sum(len(d) for d in files.values()) / 1e6:.2f} MB) to {out}")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def load_meta(folder: Path | None = None) -> dict:
    """``meta.json`` of the built hulls; AssetError saying how to build them if missing."""
    path = (collision_dir() if folder is None else Path(folder)) / META_FILE
    if not path.is_file():
        raise AssetError(f"the Panda's collision hulls are missing ({path}); run `rb assets panda-collision`")
    return dict(json.loads(path.read_text()))


def use_link_hulls(panda: mujoco.MjSpec, folder: Path | None = None) -> None:
    """Swaps the link capsules of a parsed ``panda.xml`` for the built hulls, in place (see the module docstring).

    The hull geoms get the capsules' collision bits, group and colour and no mass; the capsules keep their mass,
    lose their collision bits and move to group :data:`INERTIA_GROUP`.
    """
    folder = collision_dir() if folder is None else Path(folder)
    for link in LINKS:
        path = folder / hull_file(link)
        if not path.is_file():
            raise AssetError(f"the Panda's collision hull {path} is missing; run `rb assets panda-collision`")
        body = panda.body(link)
        bits = None
        for g in body.geoms:
            bits = bits or (g.contype, g.conaffinity)
            g.contype, g.conaffinity, g.group = 0, 0, INERTIA_GROUP
        if bits is None:
            raise AssetError(f"panda.xml's body {link} has no collision geom to replace")
        panda.add_mesh(name=hull_geom(link), file=str(path.resolve()))
        body.add_geom(
            name=hull_geom(link),
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=hull_geom(link),
            contype=bits[0],
            conaffinity=bits[1],
            group=3,
            mass=0.0,
            condim=3,
            rgba=list(HULL_RGBA),
        )


__all__ = [
    "LINKS",
    "MAX_HULL_FACES",
    "LinkHull",
    "build",
    "collision_dir",
    "hull_geom",
    "link_hull",
    "load_meta",
    "source_dir",
    "urdf_joint_origins",
    "use_link_hulls",
]
