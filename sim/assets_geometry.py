"""The asset pipeline's geometry: convex collision hulls, mass properties and surface samples of a closed mesh.

Collision in MuJoCo (and MJX) wants a few small convex hulls per object, and the physics wants a centre of mass
and an inertia; both are computed here from the cleaned mesh of :mod:`sim.assets_mesh`, deterministically (fixed
seeds, fixed direction sets), so the same input gives the same hulls. :mod:`sim.assets_build` runs these steps.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import coacd
import numpy as np
import trimesh

from rbcore.errors import AssetError


@dataclass(frozen=True)
class MassProps:
    """Mass properties in the native mesh frame."""

    volume: float
    com: np.ndarray  # (3,)
    inertia: np.ndarray  # (3, 3) about the com, for the target mass


def decompose(
    mesh: trimesh.Trimesh,
    *,
    threshold: float,
    max_convex_hull: int,
    preprocess_mode: str,
    seed: int,
    max_hull_vertices: int,
    min_hull_volume: float,
    note: Callable[[str], None],
) -> list[trimesh.Trimesh]:
    """Convex decomposition with coacd; each part re-hulled, bounded in vertices, slivers dropped."""
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
        threshold=threshold,
        max_convex_hull=max_convex_hull,
        preprocess_mode=preprocess_mode,
        decimate=False,  # coacd's decimation cuts corners; vertices are bounded by _bounded_hull instead
        seed=seed,
    )
    hulls = []
    dropped = 0
    for vertices, _ in parts:
        hull = _bounded_hull(np.asarray(vertices, dtype=float), max_hull_vertices)
        if hull is None or hull.volume < min_hull_volume:
            dropped += 1
            continue
        hulls.append(hull)
    if dropped:
        note(f"decompose: dropped {dropped} sliver hull(s) below {min_hull_volume:g} m^3")
    if not hulls:
        raise AssetError("convex decomposition produced no usable hull (is the mesh a closed solid?)")
    return hulls[:max_convex_hull]


def _support_directions(n: int) -> np.ndarray:
    """Unit directions (m, 3): the 26 axis/edge/corner directions first, then a Fibonacci sphere of n."""
    grid = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)])
    order = np.argsort(-np.count_nonzero(grid, axis=1), kind="stable")  # corners, then edges, then faces
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    fib = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    dirs = np.concatenate([grid[order], fib])
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def _bounded_hull(points: np.ndarray, max_vertices: int) -> trimesh.Trimesh | None:
    """Convex hull of points with at most ``max_vertices`` vertices.

    Larger hulls keep their extreme (support) vertices along a fixed set of directions -- box corners and
    flat bottoms first -- so the simplified hull still rests on the same support polygon (a farthest-point or
    edge-collapse simplification cuts corners, and objects then tip over from their upright pose).
    """
    try:
        hull = trimesh.convex.convex_hull(points)
    except Exception:
        return None
    if len(hull.vertices) > max_vertices:
        v = np.asarray(hull.vertices)
        keep: list[int] = []
        for direction in _support_directions(512):
            i = int(np.argmax(v @ direction))
            if i not in keep:
                keep.append(i)
                if len(keep) == max_vertices:
                    break
        hull = trimesh.convex.convex_hull(v[sorted(keep)])
    if not hull.is_volume:
        return None
    return hull


def mesh_mass_props(mesh: trimesh.Trimesh, mass: float) -> MassProps:
    """Mass properties of a closed mesh at uniform density for ``mass``."""
    volume = float(mesh.volume)
    inertia = np.asarray(mesh.moment_inertia, dtype=float) * (mass / volume)
    return MassProps(volume, np.asarray(mesh.center_mass, dtype=float), 0.5 * (inertia + inertia.T))


def hull_union_mass_props(hulls: Sequence[trimesh.Trimesh], mass: float, cells: int = 120) -> MassProps:
    """Mass properties of a union of convex hulls, integrated on a grid (``cells`` along the long side)."""
    lo = np.min([h.bounds[0] for h in hulls], axis=0)
    hi = np.max([h.bounds[1] for h in hulls], axis=0)
    step = float(np.max(hi - lo)) / cells
    axes = [lo[k] + step * (np.arange(int(np.ceil((hi[k] - lo[k]) / step))) + 0.5) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(grid), dtype=bool)
    for h in hulls:
        normals = np.asarray(h.face_normals)
        offsets = np.einsum("ij,ij->i", normals, np.asarray(h.triangles)[:, 0])
        for s in range(0, len(grid), 200_000):
            chunk = grid[s : s + 200_000]
            inside[s : s + 200_000] |= np.all(chunk @ normals.T <= offsets + 1e-12, axis=1)
    pts = grid[inside]
    if len(pts) == 0:
        return MassProps(0.0, np.zeros(3), np.eye(3))
    volume = len(pts) * step**3
    com = pts.mean(axis=0)
    r = pts - com
    m_cell = mass / len(pts)
    inertia = m_cell * (np.sum(r * r) * np.eye(3) - r.T @ r) + np.eye(3) * mass * step**2 / 6.0
    return MassProps(volume, com, inertia)


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int) -> np.ndarray:
    """Area-weighted uniform surface samples, (n, 3) float32."""
    rng = np.random.default_rng(seed)
    area = np.asarray(mesh.area_faces, dtype=float)
    faces = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    tri = np.asarray(mesh.triangles)[faces]
    pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return pts.astype(np.float32)


def inertia6(inertia: np.ndarray) -> np.ndarray:
    """(3, 3) inertia -> (6,) [ixx, iyy, izz, ixy, ixz, iyz]."""
    return np.array(
        [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]],
        dtype=float,
    )
