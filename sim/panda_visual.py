"""The Panda's visual meshes: their asset build and their use in a world spec.

``panda.xml`` draws the arm as its collision capsules. :func:`build` (``rb assets panda-visual``) turns the visual
meshes of the URDF that ships with the ``pybullet`` package (``pybullet_data/franka_panda/panda.urdf``: Franka's
franka_ros meshes, Apache-2.0) into coloured parts under ``assets/panda/visual/``, as the URDF's ``<visual>``
elements name them: ``meshes/visual/link1..6.obj``, and ``meshes/collision/link0.obj`` / ``link7.obj`` for the base
and the last link. The hand and fingers of Franka's parallel gripper are left out (our suction grippers are drawn
by their own MJCF geoms). A mesh's colours come from its materials: the texture ``colors.png`` averaged over each
face group's UVs, times the material's ``Kd``; the faces of a link with the same rounded colour make one part,
decimated to at most ``max_faces`` faces and written as binary STL, with the source, its version, checksums and the
licence beside them. The files are committed, so that only the build needs pybullet (``pip install -e
".[assets]"``).

:func:`use_link_visuals` adds the parts to the link bodies of a world spec as visual-only geoms: no collision bits,
no mass, in :data:`VISUAL_GROUP`, which the renderer shows and the ray casts (groups 0 and 2) do not see. The URDF's
visual origins are the identity (the build checks it) and its link frames are ``panda.xml``'s bodies (see
:mod:`sim.panda_collision`), so each part goes into its link's body untransformed. The links' collision geoms
(capsules or hulls) move to :data:`LINK_COLLISION_GROUP`, which the renderer draws only with ``show_collision``;
their collision bits, masses and inertias stay as they are.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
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
from sim import assets_files, assets_mesh, panda_collision

SOURCE_ORIGIN = "Franka Emika's franka_ros (franka_description) visual meshes, as shipped in pybullet_data"
LINKS = panda_collision.LINKS
TEXTURE_FILE = "colors.png"  # in meshes/visual: the palette the visual meshes' materials map
MAX_PART_FACES = 5000  # per part; the six white shells of links 1-6 (11,800-15,100 faces) and link6's dark parts
RGBA_DECIMALS = 2
META_FILE = "visual.json"
LICENCE_FILE = panda_collision.LICENCE_FILE
README_FILE = "README.md"
VISUAL_GROUP = 1  # drawn by sim.render; not seen by the ray casts of sim.raycast (groups 0 and 2)
LINK_COLLISION_GROUP = 4  # the links' capsules or hulls once the visual parts are in: drawn with show_collision only


def visual_dir() -> Path:
    """Where the parts live: ``assets/panda/visual/``."""
    return panda_dir() / "visual"


def part_name(link: str, index: int) -> str:
    """Name of a link's ``index``-th part: its file's stem, its mesh's and its geom's name in ``panda.xml``'s
    namespace (``panda/link6_visual_2`` once attached)."""
    return f"{link}_visual_{index}"


@dataclass(frozen=True)
class Material:
    """What an OBJ material gives a face's colour: ``Kd`` (3,), dissolve ``d`` and whether it maps the texture."""

    kd: tuple[float, float, float]
    d: float
    textured: bool


@dataclass(frozen=True)
class FaceGroup:
    """The faces of one ``o``/``g`` and ``usemtl`` run of an OBJ file.

    Attributes:
      name: ``<object>/<material>``, as the OBJ names them.
      material: The material's name (None where the file names none).
      faces: (n, 3) vertex indices into the file's vertices.
      uvs: (n, 3) texture-coordinate indices into the file's texture coordinates; -1 where a corner has none.
    """

    name: str
    material: str | None
    faces: np.ndarray
    uvs: np.ndarray


@dataclass(frozen=True)
class ObjMesh:
    """A triangulated OBJ file: vertices (v, 3), texture coordinates (t, 2), its face groups and its mtllib."""

    vertices: np.ndarray
    texcoords: np.ndarray
    groups: tuple[FaceGroup, ...]
    mtllib: str | None


def _index(token: str, n: int) -> int:
    """An OBJ index (1-based, or negative: relative to the end) as a 0-based one; -1 where empty."""
    if not token:
        return -1
    i = int(token)
    return i - 1 if i > 0 else n + i


def read_obj(path: Path) -> ObjMesh:
    """Reads the vertices, texture coordinates and face groups of an OBJ file (polygons fanned into triangles)."""
    verts: list[list[float]] = []
    uvs: list[list[float]] = []
    runs: dict[tuple[str, str | None], tuple[list[list[int]], list[list[int]]]] = {}
    obj, material, mtllib = "", None, None
    for line in Path(path).read_text().splitlines():
        s = line.split()
        if not s:
            continue
        if s[0] == "v":
            verts.append([float(x) for x in s[1:4]])
        elif s[0] == "vt":
            uvs.append([float(x) for x in s[1:3]])
        elif s[0] in ("o", "g"):
            obj = " ".join(s[1:])
        elif s[0] == "usemtl":
            material = s[1] if len(s) > 1 else None
        elif s[0] == "mtllib":
            mtllib = " ".join(s[1:])
        elif s[0] == "f":
            corners = [[*t.split("/"), ""][:2] for t in s[1:]]
            vi = [_index(c[0], len(verts)) for c in corners]
            ti = [_index(c[1], len(uvs)) for c in corners]
            faces, tex = runs.setdefault((obj, material), ([], []))
            for k in range(1, len(corners) - 1):
                faces.append([vi[0], vi[k], vi[k + 1]])
                tex.append([ti[0], ti[k], ti[k + 1]])
    if not runs:
        raise AssetError(f"{path} has no faces")
    groups = tuple(
        FaceGroup(f"{o}/{m}", m, np.array(f, dtype=np.int64), np.array(t, dtype=np.int64))
        for (o, m), (f, t) in runs.items()
    )
    return ObjMesh(np.array(verts, dtype=float), np.array(uvs, dtype=float).reshape(-1, 2), groups, mtllib)


def read_mtl(path: Path) -> dict[str, Material]:
    """The materials of an MTL file by name (Kd, d and whether a ``map_Kd`` texture is set)."""
    out: dict[str, Material] = {}
    name = None
    for line in Path(path).read_text().splitlines():
        s = line.split()
        if not s:
            continue
        if s[0] == "newmtl":
            name = s[1]
            out[name] = Material((1.0, 1.0, 1.0), 1.0, False)
        elif name is None:
            continue
        elif s[0] == "Kd":
            kd = tuple(float(x) for x in s[1:4])
            out[name] = Material((kd[0], kd[1], kd[2]), out[name].d, out[name].textured)
        elif s[0] == "d":
            out[name] = Material(out[name].kd, float(s[1]), out[name].textured)
        elif s[0] == "map_Kd":
            out[name] = Material(out[name].kd, out[name].d, True)
    return out


@dataclass(frozen=True)
class UrdfVisual:
    """One link's ``<visual>`` in the URDF: mesh path (relative to the URDF), material colour, origin."""

    mesh: str
    rgba: tuple[float, float, float, float]
    xyz: tuple[float, ...]
    rpy: tuple[float, ...]


def urdf_visuals(urdf: Path) -> dict[str, UrdfVisual]:
    """``{link: UrdfVisual}`` of the URDF's ``panda_link0`` .. ``panda_link7`` (materials resolved by name)."""
    root = ET.parse(urdf).getroot()
    colours: dict[str, tuple[float, float, float, float]] = {}
    for material in root.iter("material"):
        color = material.find("color")
        if color is not None and material.get("name"):
            r, g, b, a = (float(x) for x in color.get("rgba", "1 1 1 1").split())
            colours.setdefault(material.get("name", ""), (r, g, b, a))
    out = {}
    for link in root.iter("link"):
        name = link.get("name", "").removeprefix("panda_")
        visual = link.find("visual")
        mesh = None if visual is None else visual.find("geometry/mesh")
        if name not in LINKS or visual is None or mesh is None:
            continue
        used = visual.find("material")
        origin = visual.find("origin")
        out[name] = UrdfVisual(
            mesh=mesh.get("filename", "").removeprefix("package://"),
            rgba=colours.get("" if used is None else used.get("name", ""), (1.0, 1.0, 1.0, 1.0)),
            xyz=tuple(float(x) for x in ("0 0 0" if origin is None else origin.get("xyz", "0 0 0")).split()),
            rpy=tuple(float(x) for x in ("0 0 0" if origin is None else origin.get("rpy", "0 0 0")).split()),
        )
    missing = [link for link in LINKS if link not in out]
    if missing:
        raise AssetError(f"{urdf} has no mesh <visual> for {', '.join(missing)}")
    return dict(sorted(out.items()))


def check_identity_origins(visuals: dict[str, UrdfVisual]) -> None:
    """Raises AssetError unless every visual origin is the identity (the parts go into the bodies untransformed)."""
    for link, v in visuals.items():
        if any(abs(x) > 1e-12 for x in (*v.xyz, *v.rpy)):
            raise AssetError(
                f"panda.urdf's visual of {link} has origin xyz={list(v.xyz)} rpy={list(v.rpy)}; sim.panda_visual "
                "places each link's mesh in its body untransformed and takes identity origins only"
            )


def group_rgba(
    group: FaceGroup, texcoords: np.ndarray, material: Material | None, texture: np.ndarray, fallback: tuple
) -> tuple[float, ...]:
    """A face group's colour: ``Kd`` times the texture's mean over the group's UVs (``Kd`` alone where the material
    maps no texture or no corner has UVs), alpha ``d``, rounded; the URDF's ``fallback`` without a material.

    ``texture``: (h, w, 3) in [0, 1], row 0 the image's top (UV v = 1).
    """
    if material is None:
        return tuple(round(float(x), RGBA_DECIMALS) + 0.0 for x in fallback)
    colour = np.ones(3)
    uv = texcoords[group.uvs[group.uvs >= 0]]
    if material.textured and len(uv):
        h, w = texture.shape[:2]
        col = np.floor(np.mod(uv[:, 0], 1.0) * w).astype(int).clip(0, w - 1)
        row = np.floor((1.0 - np.mod(uv[:, 1], 1.0)) * h).astype(int).clip(0, h - 1)
        colour = texture[row, col].mean(axis=0)
    rgba = (*(colour * np.array(material.kd)), material.d)
    return tuple(round(float(x), RGBA_DECIMALS) + 0.0 for x in rgba)


def _pair_distances(tri: np.ndarray, points: np.ndarray, pi: np.ndarray, ti: np.ndarray) -> np.ndarray:
    """Per point, the least distance to the triangles it is paired with (inf where it has none)."""
    d = np.linalg.norm(trimesh.triangles.closest_point(tri[ti], points[pi]) - points[pi], axis=1)
    out = np.full(len(points), np.inf)
    np.minimum.at(out, pi, d)
    return out


def surface_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Exact distance (m) of each of ``points`` (n, 3) to a mesh's surface, (n,).

    The 8 triangles of nearest centroid give each point a bound; then every triangle that could be nearer is tried:
    those whose centroid lies within the bound plus their reach from it (the 2 % of largest reach: all of them).
    """
    from scipy.spatial import cKDTree

    tri = mesh.triangles
    centroid = tri.mean(axis=1)
    reach = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
    every = np.arange(len(points))
    near = cKDTree(centroid).query(points, k=min(8, len(tri)))[1].reshape(len(points), -1)
    bound = _pair_distances(tri, points, np.repeat(every, near.shape[1]), near.ravel())
    cut = float(np.quantile(reach, 0.98))
    small, big = np.flatnonzero(reach <= cut), np.flatnonzero(reach > cut)
    hits = cKDTree(centroid[small]).query_ball_point(points, bound + cut)
    pi = np.concatenate([np.repeat(every, [len(h) for h in hits]), np.repeat(every, len(big))])
    nearby = small[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])]
    ti = np.concatenate([nearby, np.tile(big, len(points))])
    return np.minimum(bound, _pair_distances(tri, points, pi, ti))


def deviation(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """The larger of how far (m) ``a``'s vertices lie off ``b``'s surface and ``b``'s off ``a``'s."""
    return max(float(surface_distance(a.vertices, b).max()), float(surface_distance(b.vertices, a).max()))


def _r(x: float) -> float:
    return float(f"{float(x) + 0.0:.6g}")


@dataclass(frozen=True)
class VisualPart:
    """One part as built.

    Attributes:
      link: ``link0`` .. ``link7``.
      index: The part's index within its link (:func:`part_name`).
      stl: Binary STL bytes (link frame, metres).
      stats: What visual.json records of it (colour, source groups, face counts, deviation).
    """

    link: str
    index: int
    stl: bytes
    stats: dict[str, Any]


def link_parts(
    link: str,
    obj: ObjMesh,
    materials: dict[str, Material],
    fallback: tuple,
    texture: np.ndarray,
    max_faces: int,
    note: Callable[[str], None],
) -> list[VisualPart]:
    """A link's visual mesh as one part per colour (:func:`group_rgba`; ``fallback`` for the groups without a
    material), each cleaned and decimated to at most ``max_faces`` faces."""
    by_colour: dict[tuple[float, ...], list[FaceGroup]] = {}
    for g in obj.groups:
        material = materials.get(g.material) if g.material is not None else None
        by_colour.setdefault(group_rgba(g, obj.texcoords, material, texture, fallback), []).append(g)
    parts = []
    for index, (rgba, groups) in enumerate(by_colour.items()):
        faces = np.concatenate([g.faces for g in groups])
        used, inverse = np.unique(faces, return_inverse=True)
        mesh = trimesh.Trimesh(obj.vertices[used], inverse.reshape(-1, 3), process=False)
        lines: list[str] = []
        assets_mesh.clean(mesh, lines.append)
        out = assets_mesh.decimate(mesh, max_faces, lines.append)
        note(f"{part_name(link, index)} rgba {list(rgba)}: " + "; ".join(lines))
        stats: dict[str, Any] = {
            "link": link,
            "file": f"{part_name(link, index)}.stl",
            "rgba": list(rgba),
            "source_groups": [g.name for g in groups],
            "source_faces": len(faces),
            "faces": len(out.faces),
            "vertices": len(out.vertices),
            # the decimation's deviation: the cleaned mesh's vertices off the written surface, and the reverse (m)
            "deviation_m": _r(deviation(mesh, out)) if out is not mesh else 0.0,
        }
        parts.append(VisualPart(link, index, assets_files.stl_bytes(out), stats))
    return parts


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _readme(meta: dict[str, Any]) -> str:
    rows = "\n".join(
        f"| {p['file']} | {', '.join(f'{x:.2f}' for x in p['rgba'])} | {p['source_faces']} | {p['faces']} | "
        f"{1000 * p['deviation_m']:.2f} |"
        for p in meta["parts"]
    )
    src = meta["source"]
    total = sum(p["faces"] for p in meta["parts"])
    return f"""# assets/panda/visual/ (generated by `rb assets panda-visual`; do not edit)

The Panda's links as drawn in every picture (`sim.panda_visual`): coloured parts in the link frames (metres), added
to the link bodies of every world as visual-only geoms (no collision, no mass).

Source: {src["origin"]}: `{src["files"]}` of the PyPI package **{src["package"]} {src["version"]}**, as the URDF's
`<visual>` elements name them (links 1-6 their visual meshes, links 0 and 7 their collision meshes; the parallel
gripper's hand and fingers are left out). Licence **{src["licence"]}** (`{LICENCE_FILE}` here is the copy shipped
beside the meshes). Modified: each face group's colour is the texture `{TEXTURE_FILE}` averaged over its UVs times
its material's Kd (the URDF's material colour where the mesh names none), rounded to {meta["rgba_decimals"]}
decimals; the faces of a link with one colour form a part, decimated to at most {meta["max_faces"]} faces (quadric
edge collapse) and written as binary STL. Checksums of the sources and of these files: `{META_FILE}`.

| part | rgba | source faces | faces | decimation deviation, mm |
|---|---|---|---|---|
{rows}

{len(meta["parts"])} parts, {total} faces.
"""


def build(out_dir: Path | None = None, max_faces: int = MAX_PART_FACES, log: Callable[[str], None] = print) -> dict:
    """Builds the parts from the installed pybullet_data into ``out_dir`` (default :func:`visual_dir`).

    Writes ``link<i>_visual_<k>.stl``, ``visual.json``, ``LICENSE.txt`` and ``README.md``; the same source and
    ``max_faces`` give byte-identical files. Returns the meta dict.

    Raises:
      AssetError: pybullet is not installed, the URDF's visuals are not as this build takes them (a missing link,
        an origin other than the identity), or a mesh cannot be read.
    """
    from PIL import Image

    src = panda_collision.source_dir("the Panda's visual meshes", visual_dir())
    out = visual_dir() if out_dir is None else Path(out_dir)
    urdf = src / "panda.urdf"
    visuals = urdf_visuals(urdf)
    check_identity_origins(visuals)
    texture_path = src / "meshes" / "visual" / TEXTURE_FILE
    if not texture_path.is_file():
        raise AssetError(f"pybullet_data has no {texture_path.relative_to(src.parent)} (looked in {texture_path})")
    texture = np.asarray(Image.open(texture_path).convert("RGB"), dtype=float) / 255.0
    parts: list[VisualPart] = []
    sources: dict[str, Path] = {}
    for link, visual in visuals.items():
        obj_path = src / visual.mesh
        if not obj_path.is_file():
            raise AssetError(f"panda.urdf's visual mesh of {link} is missing: {obj_path}")
        obj = read_obj(obj_path)
        sources[visual.mesh] = obj_path
        materials: dict[str, Material] = {}
        if obj.mtllib and (obj_path.parent / obj.mtllib).is_file():  # the collision meshes' mtllib is not shipped
            materials = read_mtl(obj_path.parent / obj.mtllib)
            sources[str(Path(visual.mesh).parent / obj.mtllib)] = obj_path.parent / obj.mtllib
        lines: list[str] = []
        parts += link_parts(link, obj, materials, visual.rgba, texture, max_faces, lines.append)
        for line in lines:
            log(f"{link}: {line}")
    licence = (src / LICENCE_FILE).read_bytes()
    sources[f"meshes/visual/{TEXTURE_FILE}"] = texture_path
    sources["panda.urdf"] = urdf
    meta = {
        "generated_by": "rb assets panda-visual (sim.panda_visual.build)",
        "source": {
            "package": panda_collision.SOURCE_PACKAGE,
            "version": importlib.metadata.version(panda_collision.SOURCE_PACKAGE),
            "origin": SOURCE_ORIGIN,
            "files": f"pybullet_data/{panda_collision.SOURCE_DIR}/meshes/visual/link1..6.obj, "
            "meshes/collision/link0.obj, link7.obj",
            "licence": panda_collision.SOURCE_LICENCE,
            "licence_file": f"pybullet_data/{panda_collision.SOURCE_DIR}/{LICENCE_FILE}",
            "sha256": {
                **{name: _sha256(path.read_bytes()) for name, path in sorted(sources.items())},
                LICENCE_FILE: _sha256(licence),
            },
        },
        "max_faces": max_faces,
        "rgba_decimals": RGBA_DECIMALS,
        "urdf_visual_origins": {link: {"xyz": list(v.xyz), "rpy": list(v.rpy)} for link, v in visuals.items()},
        "parts": [{**p.stats, "sha256": _sha256(p.stl)} for p in parts],
    }
    files = {p.stats["file"]: p.stl for p in parts}
    panda_collision.write_folder(out, files, licence, {META_FILE: meta}, _readme(meta), log)
    return meta


def load_meta(folder: Path | None = None) -> dict:
    """``visual.json`` of the built parts; AssetError saying how to build them if missing or unreadable."""
    path = (visual_dir() if folder is None else Path(folder)) / META_FILE
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError) as e:
        raise AssetError(f"the Panda's visual meshes are broken ({path}: {e}); run `rb assets panda-visual`") from e


def use_link_visuals(world: mujoco.MjSpec, prefix: str = "panda/", folder: Path | None = None) -> bool:
    """Adds the built parts to the Panda's link bodies of a world spec, in place (see the module docstring).

    The parts are mesh geoms without collision bits or mass in :data:`VISUAL_GROUP`; the links' collision geoms
    move to :data:`LINK_COLLISION_GROUP`. Without the folder the spec is left as it is (pictures then show the
    collision geoms) and False is returned.

    Raises:
      AssetError: the folder is there but its ``visual.json`` or a part it lists is missing or unreadable.
    """
    folder = visual_dir() if folder is None else Path(folder)
    if not folder.is_dir():
        return False
    parts = load_meta(folder).get("parts", [])
    for link in LINKS:
        body = world.body(prefix + link)
        if body is None:
            raise AssetError(f"the world spec has no body {prefix}{link} to draw the Panda's visual meshes in")
        for g in body.geoms:
            if g.contype or g.conaffinity:
                g.group = LINK_COLLISION_GROUP
    for p in parts:
        path = folder / p["file"]
        if not path.is_file():
            raise AssetError(f"the Panda's visual mesh {path} is missing; run `rb assets panda-visual`")
        name = prefix + Path(p["file"]).stem
        world.add_mesh(name=name, file=str(path.resolve()), inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
        world.body(prefix + p["link"]).add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=name,
            contype=0,
            conaffinity=0,
            group=VISUAL_GROUP,
            mass=0.0,
            rgba=list(p["rgba"]),
        )
    return True


__all__ = [
    "LINK_COLLISION_GROUP",
    "MAX_PART_FACES",
    "VISUAL_GROUP",
    "FaceGroup",
    "Material",
    "ObjMesh",
    "UrdfVisual",
    "VisualPart",
    "build",
    "check_identity_origins",
    "deviation",
    "group_rgba",
    "link_parts",
    "load_meta",
    "part_name",
    "read_mtl",
    "read_obj",
    "surface_distance",
    "urdf_visuals",
    "use_link_visuals",
    "visual_dir",
]
