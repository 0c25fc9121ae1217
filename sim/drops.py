"""Released-object settling ("drops"): the labelling workload of reorientation poses.

A drop releases one object at rest at a pose above the table and simulates it until the window settle test
(:mod:`sim.settle`) says it rests, it leaves the table, or the horizon passes. This module holds what both
engines share -- the drop world (table + one object, the world's physics), the result type, resting-face
classification -- and the MuJoCo C reference engine; :mod:`sim.settle_mjx` is the batched MJX engine, and
:mod:`sim.settle_engines` puts every engine behind one interface.
"""

import functools
import json
from dataclasses import dataclass, fields

import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.errors import ConfigError, unknown
from rbcore.paths import objects_dir
from rbcore.world import PILE_CENTER_XY
from sim import objects, scene
from sim.settle import DROP_SETTLE, SettleParams, WindowSettle


def default_config() -> ConfigDict:
    """Drop physics of the labels: the world's (:func:`sim.scene.default_config`: box table, MuJoCo's 100 / 50
    solver caps), the object as one convex hull, and the leave-the-table rule.

    This is the physics the executed robot's releases come to rest in, so its labels predict the executed rest better
    than :func:`batched_config`'s (docs/BENCHMARKS.md, "The learned method on the task set", labels against
    execution).
    Leaving the table is judged by the footprint ``table_half_size`` around ``table_center``.
    """
    c = scene.default_config()
    c.min_z = -0.05
    # Contact dimensionality of the object's geoms: 0 keeps the assets' (condim 6: sliding, torsional and rolling
    # friction); 3 is sliding friction only, cheaper (see docs/BENCHMARKS.md for speed and agreement).
    c.contact_condim = 0
    # The object's collision shape: "hull", one convex hull of all its convex pieces; "pieces", the assets' pieces.
    # Against a table the two are the same shape: a flat top only ever touches the extreme points of a body, and
    # those are the vertices of the union's hull (mass and inertia are the assets' explicit ones either way). MuJoCo
    # makes contact points per geom pair, so the contact model differs a little (resting faces agree with the
    # pieces' for most drops). One hull means one collision pair instead of up to 16: MuJoCo C settles a drop faster,
    # and the batched engine pays every pair in every step (figures: docs/BENCHMARKS.md, "Settle engines on the GPU
    # machine", the collision shape). Objects resting on other objects need the pieces.
    c.collision = "hull"
    return c


def batched_config() -> ConfigDict:
    """Drop physics of the batched engines (:mod:`sim.settle_mjx`, :mod:`sim.planar`): :func:`default_config` on a
    plane, with solver caps for speed.

    The table is a plane: MJX's box-mesh contacts let resting objects slide, its plane-mesh contacts agree with
    MuJoCo C; and a plane is unchanged by the moves and turns of planar groups. MJX runs a batch's solver loop until
    its slowest slot converges, so every iteration allowed is paid in every step. 4 / 8 are the fewest iterations
    that leave the resting faces of random drops (one hull, MuJoCo C) as MuJoCo's 100 / 50 give them, within the
    noise of a perturbed release and without timeouts; 3 / 8, 4 / 6 and 4 / 4 do not (docs/BENCHMARKS.md, "Settle
    engines on the GPU machine", solver iterations). Releases near a tipping point are another matter: executed
    reorientations rest less often on the face this physics predicts than on the one :func:`default_config`'s does
    (docs/BENCHMARKS.md, "The learned method on the task set", labels against execution).
    """
    c = default_config()
    c.table_type = "plane"
    c.iterations = 4
    c.ls_iterations = 8
    return c


COLLISIONS = ("hull", "pieces")


@dataclass(frozen=True)
class DropResult:
    """Outcome of N drops.

    Attributes:
      poses: (N, 7) final T_world_obj.
      settled: (N,) passed the settle test before the horizon.
      left_table: (N,) ended below the table top or outside its footprint.
      time_to_rest: (N,) sim seconds from release to the settle decision (the horizon for timeouts).
    """

    poses: np.ndarray
    settled: np.ndarray
    left_table: np.ndarray
    time_to_rest: np.ndarray

    @property
    def timed_out(self) -> np.ndarray:
        """(N,) neither settled nor left the table within the horizon."""
        return ~self.settled & ~self.left_table

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, index) -> "DropResult":
        """The results of a slice (or index array) of the drops."""
        return DropResult(*(getattr(self, f.name)[index] for f in fields(DropResult)))

    @staticmethod
    def concatenate(results: "list[DropResult]") -> "DropResult":
        """One result of several, in order."""
        return DropResult(*(np.concatenate([getattr(r, f.name) for r in results]) for f in fields(DropResult)))


def drop_world(class_name: str, config: ConfigDict | None = None) -> scene.World:
    """Table and one free object (no visual mesh; one hull or its pieces, ``collision``), with the drops' physics."""
    c = config or default_config()
    spec = scene.new_world_spec(c, gripper=None)
    slots = [scene.ObjectSlot(class_name, np.array([*PILE_CENTER_XY, 0.5, 1.0, 0.0, 0.0, 0.0]))]
    scene.add_objects(spec, slots, gripper=None, visuals=False)
    collision = c.get("collision", "pieces")
    if collision not in COLLISIONS:
        raise ConfigError(unknown("collision", collision, COLLISIONS))
    if collision == "hull":
        _merge_pieces(spec, f"obj0/{class_name}", objects.load(class_name).hull_vertices())
    condim = c.get("contact_condim", 0)
    if condim:
        if condim not in (1, 3, 4, 6):
            raise ConfigError(f"contact_condim must be 0 (the assets'), 1, 3, 4 or 6, got {condim}")
        for g in spec.geoms:
            g.condim = condim
    return scene.compile_world(spec, slots, gripper=None)


def _settle_world(class_name: str, c: ConfigDict) -> scene.World:
    """:func:`drop_world`, compiled once per class, physics and asset version in this process. The settle loop only
    reads the model (each call steps its own MjData), and callers that settle one drop at a time (the learned
    method's regrasp screen, the rest records) would otherwise compile the world for every drop."""
    meta = objects_dir().resolve() / class_name / objects.META_NAME
    st = meta.stat() if meta.is_file() else None  # a missing class: drop_world raises the registry's error
    stamp = None if st is None else (str(meta), st.st_mtime_ns, st.st_size)
    return _cached_world(class_name, json.dumps(c.to_dict(), sort_keys=True), stamp)


@functools.lru_cache(maxsize=32)
def _cached_world(class_name: str, config_json: str, stamp: tuple | None) -> scene.World:
    del stamp  # the asset folder's meta.json path and stat: a rebuilt class compiles again
    return drop_world(class_name, ConfigDict(json.loads(config_json)))


def _merge_pieces(spec: mujoco.MjSpec, body_name: str, vertices: np.ndarray) -> None:
    """Replaces a body's collision pieces by one convex mesh of ``vertices`` (its pieces' vertices), with their
    contact properties (which must be the same for all pieces)."""
    from scipy.spatial import ConvexHull

    body = spec.body(body_name)
    pieces = [g for g in body.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.contype != 0]
    if not pieces:
        raise ConfigError(f"{body_name} has no collision meshes to merge")
    names = ("contype", "conaffinity", "condim", "friction", "solref", "solimp", "solmix", "margin", "gap", "priority")

    def contact(g: mujoco.MjsGeom) -> list:
        return [np.asarray(getattr(g, a)).tolist() for a in names]

    first = pieces[0]
    if any(contact(g) != contact(first) for g in pieces[1:]):
        raise ConfigError(f"{body_name}: its pieces differ in contact properties; use collision='pieces'")
    mesh = spec.add_mesh(name=f"{body_name}/union")
    mesh.uservert = vertices[ConvexHull(vertices).vertices].astype(np.float32).ravel().tolist()  # MuJoCo hulls them
    keep = {a: getattr(first, a) for a in (*names, "group")}
    for g in pieces:
        mesh_name = g.meshname
        spec.delete(g)
        spec.delete(spec.mesh(mesh_name))
    geom = body.add_geom(name=f"{body_name}/union", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, mass=0)
    for a, v in keep.items():
        setattr(geom, a, v)


def off_table(poses: np.ndarray, config: ConfigDict, footprint: bool = True) -> np.ndarray:
    """(...,) whether poses (..., 7) (or positions (..., 3)) are off the table top: below ``min_z`` or
    (``footprint``) off its footprint."""
    below = poses[..., 2] < config.min_z
    if not footprint:
        return below
    tx, ty = config.table_center
    hx, hy, _ = config.table_half_size
    return below | (np.abs(poses[..., 0] - tx) > hx) | (np.abs(poses[..., 1] - ty) > hy)


def check_poses(poses: np.ndarray) -> np.ndarray:
    """Validates drop poses (N, 7): finite, unit quaternions; raises ConfigError naming the first bad row."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ConfigError(f"drop poses must have shape (N, 7), got {poses.shape}")
    bad = ~np.isfinite(poses).all(axis=1) | (np.abs(np.linalg.norm(poses[:, 3:], axis=1) - 1.0) > 1e-6)
    if bad.any():
        raise ConfigError(f"drop pose {int(np.flatnonzero(bad)[0])} is not finite or its quaternion is not unit")
    return poses


def settle_c(
    class_name: str, poses: np.ndarray, params: SettleParams = DROP_SETTLE, config: ConfigDict | None = None
) -> DropResult:
    """The reference engine: each drop simulated one after another with MuJoCo C (``mj_step``)."""
    return _settle_c(class_name, poses, params, config or default_config(), footprint=True, record=False)[0]


@dataclass(frozen=True)
class DropTrajectories:
    """Drops simulated by MuJoCo C judging only the table's height, not its footprint, with their window poses.

    What a drop does on the infinite table does not depend on where on it, or turned how far about the vertical,
    it was released; :mod:`sim.planar` moves these trajectories to other releases and applies the footprint there.

    Attributes:
      result: The drops' results; ``left_table`` means only below ``min_z``.
      windows: (N, K + 1, 7) the pose at release and at each window boundary (K windows fit in the horizon); a
        drop's rows after its last window repeat its final pose.
      n_windows: (N,) windows each drop ran.
      window_time: Sim seconds per window.
    """

    result: DropResult
    windows: np.ndarray
    n_windows: np.ndarray
    window_time: float

    @staticmethod
    def concatenate(parts: "list[DropTrajectories]") -> "DropTrajectories":
        """One set of several, in order (window arrays padded with each drop's final pose to the longest)."""
        k = max(p.windows.shape[1] for p in parts)
        return DropTrajectories(
            result=DropResult.concatenate([p.result for p in parts]),
            windows=np.concatenate(
                [np.pad(p.windows, ((0, 0), (0, k - p.windows.shape[1]), (0, 0)), "edge") for p in parts]
            ),
            n_windows=np.concatenate([p.n_windows for p in parts]),
            window_time=parts[0].window_time,
        )


def _pad_windows(traces: list[np.ndarray], length: int) -> np.ndarray:
    """(N, length, 7) from traces (k_i, 7), each padded with its last pose."""
    out = np.empty((len(traces), length, 7))
    for i, t in enumerate(traces):
        out[i, : len(t)] = t
        out[i, len(t) :] = t[-1]
    return out


def drop_trajectories_c(
    class_name: str, poses: np.ndarray, params: SettleParams = DROP_SETTLE, config: ConfigDict | None = None
) -> DropTrajectories:
    """Like :func:`settle_c`, but ignoring the table's footprint and recording the pose at every window boundary."""
    traj = _settle_c(class_name, poses, params, config or default_config(), footprint=False, record=True)[1]
    assert traj is not None
    return traj


def _settle_c(
    class_name: str, poses: np.ndarray, params: SettleParams, c: ConfigDict, footprint: bool, record: bool
) -> tuple[DropResult, DropTrajectories | None]:
    poses = check_poses(poses)
    world = _settle_world(class_name, c)
    m = world.model
    d = mujoco.MjData(m)
    steps = max(1, round(params.window / m.opt.timestep))
    n = len(poses)
    out = np.zeros((n, 7))
    settled = np.zeros(n, bool)
    left = np.zeros(n, bool)
    t_rest = np.zeros(n)
    n_windows = np.zeros(n, int)
    traces: list[np.ndarray] = []
    for i, pose in enumerate(poses):
        mujoco.mj_resetData(m, d)
        world.set_object_poses(d, pose[None])
        tracker = WindowSettle(1, params)
        tracker.update(pose[None])
        trace = [pose]
        while d.time < params.horizon - 1e-9:
            mujoco.mj_step(m, d, nstep=steps)
            n_windows[i] += 1
            p = world.object_poses(d)
            if record:
                trace.append(p[0])
            if off_table(p, c, footprint)[0]:
                left[i] = True
                break
            if tracker.update(p)[0]:
                settled[i] = True
                break
        out[i] = world.object_poses(d)[0]
        t_rest[i] = d.time
        if record:
            traces.append(np.array(trace))
    result = DropResult(out, settled, left, t_rest)
    if not record:
        return result, None
    windows = _pad_windows(traces, max((len(t) for t in traces), default=1))
    return result, DropTrajectories(result, windows, n_windows, steps * m.opt.timestep)


def random_drop_poses(
    class_name: str, n: int, rng: np.random.Generator, clearance: float = 0.02, area=((0.25, 0.75), (-0.55, -0.25))
) -> np.ndarray:
    """Drop poses (n, 7): uniform SO(3) orientations, lowest hull vertex ``clearance`` above the table, uniform xy
    in ``area`` ((x_lo, x_hi), (y_lo, y_hi)); the default area is the original work's reorientation area."""
    from rbcore.geometry import quat_to_mat, random_quat

    verts = objects.load(class_name).hull_vertices()
    q = random_quat(rng, n)
    low = np.einsum("nij,vj->nvi", quat_to_mat(q), verts)[..., 2].min(axis=1)
    (x0, x1), (y0, y1) = area
    xy = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], axis=1)
    return np.concatenate([xy, (clearance - low)[:, None], q], axis=1)


def resting_face(poses: np.ndarray) -> np.ndarray:
    """Which object axis points up, (N,) int in 0..5 for +x, -x, +y, -y, +z, -z (the face it rests on is opposite)."""
    from rbcore.geometry import quat_to_mat

    up = quat_to_mat(np.asarray(poses)[:, 3:])[:, 2, :]  # world z expressed in each object frame
    axis = np.argmax(np.abs(up), axis=1)
    sign = np.take_along_axis(up, axis[:, None], axis=1)[:, 0] < 0
    return 2 * axis + sign.astype(int)


@dataclass(frozen=True)
class RestAgreement:
    """How the drop that labels a release compares with where the object actually came to rest.

    Attributes:
      predicted: (7,) the drop's final pose (:func:`settle_c` of the planned release).
      same_face: Predicted and actual rest with the same object axis up (:func:`resting_face`).
      position_error: Horizontal distance (m) between the predicted and the actual origin.
      tilt_error: Angle (rad) between the world vertical seen from the object in the two poses (0 when the object
        rests on the same face, whatever its yaw).
      release_offset: Distance (m) between the planned release pose and the object's pose when the cup let go
        (0 when not given).
      release_angle: Rotation angle (rad) between the two.
      same_face_from_release: The drop from the object's pose at release rests on the actual face: with
        ``same_face`` False, the physics agrees and the release was off; with it False too, the drop world is not
        the execution's (None when the release pose is not given).
      planned, actual, released: (7,) the poses compared (``released`` None when not given), kept so that a record
        can be settled again in another drop world.
    """

    predicted: np.ndarray
    same_face: bool
    position_error: float
    tilt_error: float
    release_offset: float = 0.0
    release_angle: float = 0.0
    same_face_from_release: bool | None = None
    planned: np.ndarray | None = None
    actual: np.ndarray | None = None
    released: np.ndarray | None = None


def rest_agreement(
    class_name: str, planned: np.ndarray, actual: np.ndarray, released: np.ndarray | None = None
) -> RestAgreement:
    """The drop that labels a release (the datagen's reference engine and physics) against the actual rest pose.

    Args:
      class_name: Object class.
      planned: (7,) pose the object was to be released at (what the label simulates).
      actual: (7,) pose it came to rest at.
      released: (7,) its pose when the cup let go, if known.
    """
    from rbcore.geometry import quat_angle, quat_to_mat

    starts = np.asarray(planned, dtype=float)[None]
    if released is not None:
        starts = np.concatenate([starts, np.asarray(released, dtype=float)[None]])
    drops_ = settle_c(class_name, starts).poses
    both = np.stack([drops_[0], np.asarray(actual, dtype=float)])
    up = quat_to_mat(both[:, 3:])[:, 2, :]
    faces = resting_face(np.concatenate([both, drops_[1:]]))
    out = {
        "planned": starts[0],
        "actual": both[1],
        "released": None if released is None else starts[1],
        "predicted": drops_[0],
        "same_face": bool(faces[0] == faces[1]),
        "position_error": float(np.linalg.norm(both[0, :2] - both[1, :2])),
        "tilt_error": float(np.arccos(np.clip(np.dot(up[0], up[1]), -1.0, 1.0))),
    }
    if released is not None:
        out["release_offset"] = float(np.linalg.norm(starts[1, :3] - starts[0, :3]))
        out["release_angle"] = float(quat_angle(starts[1, 3:], starts[0, 3:]))
        out["same_face_from_release"] = bool(faces[2] == faces[1])
    return RestAgreement(**out)
