"""The asset pipeline's input side: read a mesh file, validate it, clean it, bound its size and close it if it is
open.

Scanned and user meshes arrive with duplicate vertices, degenerate faces, fins, holes and, at times, millions of
faces; everything the later steps (convex decomposition, mass properties) need is a clean, closed triangle mesh of
bounded size, and this module either makes one or says why the file cannot be used. :mod:`sim.assets_build` runs
these steps.
"""

import importlib.util
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

from rbcore.errors import AssetError

MESH_SUFFIXES = (".obj", ".ply", ".stl")


def check_file(path: Path) -> None:
    """Rejects missing files and unsupported suffixes."""
    if not path.is_file():
        raise AssetError(f"mesh file {path} does not exist")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise AssetError(f"unsupported mesh format {path.suffix!r} ({path}); supported: {', '.join(MESH_SUFFIXES)}")


def load_mesh(path: Path) -> trimesh.Trimesh:
    """Loads a mesh file as one triangle mesh."""
    check_file(path)
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise AssetError(f"{path} is not a readable mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise AssetError(f"{path} is not a readable mesh: it contains no triangles (empty or not a mesh file)")
    if not np.isfinite(mesh.vertices).all():
        raise AssetError(f"{path} is not a valid mesh: it has non-finite vertex coordinates")
    return mesh


def check_size(mesh: trimesh.Trimesh, min_extent: float, max_extent: float) -> None:
    """Rejects meshes whose largest extent is absurd (wrong units, mostly)."""
    largest = float(np.max(mesh.extents))
    if largest > max_extent:
        raise AssetError(f"mesh is too large: largest extent {largest:.3g} m > {max_extent} m (is it in millimetres?)")
    if largest < min_extent:
        raise AssetError(
            f"mesh is too small: largest extent {largest:.3g} m < {min_extent} m (meshes must be in metres)"
        )


def clean(mesh: trimesh.Trimesh, note: Callable[[str], None]) -> None:
    """Merges duplicate vertices and drops degenerate and duplicate faces, in place."""
    nv, nf = len(mesh.vertices), len(mesh.faces)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise AssetError("mesh contains only degenerate triangles (empty after cleaning)")
    note(f"clean: {nv} -> {len(mesh.vertices)} vertices, {nf} -> {len(mesh.faces)} faces")


def decimate(mesh: trimesh.Trimesh, max_faces: int, note: Callable[[str], None]) -> trimesh.Trimesh:
    """The mesh itself if it has at most ``max_faces`` faces, else its quadric decimation to about that many.

    Convex decomposition's time and memory grow with the face count (1.3 M faces ran over 300 s at 2.2 GB inside
    coacd); its hulls, cut to a few dozen vertices each, lose nothing at a few ten thousand faces.
    """
    n = len(mesh.faces)
    if n <= max_faces:
        return mesh
    if importlib.util.find_spec("fast_simplification") is None:  # trimesh's decimation backend
        raise AssetError(
            f"the mesh has {n} faces, more than max_faces {max_faces}; decimating it needs the fast-simplification "
            "package (pip install fast-simplification), or raise max_faces"
        )
    out = mesh.simplify_quadric_decimation(face_count=max_faces)
    out.update_faces(out.nondegenerate_faces())
    out.remove_unreferenced_vertices()
    note(f"decimate: {n} -> {len(out.faces)} faces (more than max_faces {max_faces}; quadric edge collapse)")
    return out


def _edge_counts(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Unique sorted edges (e, 2) and how many faces use each, (e,)."""
    edges, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    return edges, counts


def open_edge_fraction(mesh: trimesh.Trimesh) -> float:
    """Fraction of edges used by other than exactly two faces."""
    _, counts = _edge_counts(mesh)
    return float(np.mean(counts != 2))


def repair(mesh: trimesh.Trimesh, note: Callable[[str], None]) -> bool:
    """Closes the mesh in place if it can; returns whether it is watertight with positive volume after."""
    if not mesh.is_watertight:
        bad = Counter(int(c) for c in _edge_counts(mesh)[1] if c != 2)
        note(
            f"repair: mesh is not watertight ({bad.get(1, 0)} open edges, "
            f"{sum(v for k, v in bad.items() if k > 2)} non-manifold edges)"
        )
        removed = _drop_dangling_faces(mesh)
        if removed:
            note(f"repair: removed {removed} dangling face(s) on non-manifold edges")
        if not mesh.is_watertight:
            n_holes, n_faces = _fill_holes(mesh)
            note(f"repair: filled {n_holes} hole(s) with {n_faces} face(s)")
        note(f"repair: watertight after repair: {mesh.is_watertight}")
    trimesh.repair.fix_normals(mesh)
    if not mesh.is_watertight:
        return False
    if mesh.volume < 0:
        mesh.invert()
    # A closed but flat shell (e.g. a filled sheet) encloses no volume: not usable.
    return bool(mesh.volume > 1e-3 * float(np.prod(mesh.extents)) and mesh.volume > 1e-9)


def _drop_dangling_faces(mesh: trimesh.Trimesh) -> int:
    """Removes faces that touch both an open edge and a non-manifold edge (fins), repeatedly."""
    removed = 0
    while True:
        edges, counts = _edge_counts(mesh)
        lookup = {(int(a), int(b)): int(c) for (a, b), c in zip(edges, counts, strict=True)}
        per_face = np.array([lookup[(int(a), int(b))] for a, b in mesh.edges_sorted]).reshape(-1, 3)
        fins = (per_face == 1).any(axis=1) & (per_face > 2).any(axis=1)
        if not fins.any():
            return removed
        removed += int(fins.sum())
        mesh.update_faces(~fins)
        mesh.remove_unreferenced_vertices()


def _fill_holes(mesh: trimesh.Trimesh) -> tuple[int, int]:
    """Closes simple boundary loops with triangle fans, in place; returns (holes filled, faces added)."""
    half = np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    _, inverse, counts = np.unique(np.sort(half, axis=1), axis=0, return_inverse=True, return_counts=True)
    boundary = half[counts[inverse.ravel()] == 1]
    nxt: dict[int, list[int]] = {}
    for a, b in boundary.tolist():
        nxt.setdefault(a, []).append(b)
    if any(len(v) > 1 for v in nxt.values()):
        return 0, 0  # loops touching at a vertex: not a simple hole
    new_faces = []
    n_holes = 0
    seen: set[int] = set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        while True:
            seen.add(loop[-1])
            b = nxt[loop[-1]][0]
            if b == start:
                break
            if b in seen or b not in nxt:
                return 0, 0
            loop.append(b)
        # Boundary half-edges run v_i -> v_i+1 in the existing faces; the fill must run them backwards.
        new_faces += [[loop[0], loop[i + 1], loop[i]] for i in range(1, len(loop) - 1)]
        n_holes += 1
    if new_faces:
        mesh.faces = np.concatenate([mesh.faces, np.asarray(new_faces, dtype=np.int64)])
    return n_holes, len(new_faces)
