"""The canonical upright orientation of a new object class, found by letting it settle in MuJoCo.

Scanned meshes rarely rest exactly in their nominal pose; the upright pose recorded in ``meta.json`` is where the
object actually comes to rest with the world's physics, so that a goal pose "upright" is one the object keeps.
:mod:`sim.assets_build` calls this on the generated files before they are written.
"""

from collections.abc import Sequence

import mujoco
import numpy as np
import trimesh

from rbcore.errors import AssetError
from rbcore.geometry import quat_mul as _quat_mul
from rbcore.geometry import quat_to_mat as _quat_to_mat
from sim.objects import MJCF_NAME


def settled_upright(
    name: str, files: dict[str, bytes], hulls: Sequence[trimesh.Trimesh], nominal: np.ndarray
) -> tuple[np.ndarray, float]:
    """The canonical upright orientation: where the object comes to rest when set down in its nominal one.

    Scanned meshes rarely have flat bottoms, so the nominal (native) orientation is not exactly at rest; the
    object is released 1 mm above a plane in MuJoCo with the world's physics (:func:`sim.scene.default_config`),
    left for 3 s, and its resting orientation, turned about z back to the nominal heading, is returned with its
    angle (deg) from the nominal one.
    """
    from sim.scene import default_config as physics_config  # sim.scene imports the registry, not this module

    try:
        spec = mujoco.MjSpec.from_string(files[MJCF_NAME].decode(), assets=dict(files))
    except ValueError as e:
        raise AssetError(f"the generated MJCF of {name} does not compile: {e}") from e
    physics = physics_config()
    spec.option.timestep = physics.timestep
    spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{physics.cone.upper()}")
    spec.option.impratio = physics.impratio
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 1],
        friction=[physics.friction, 0.005, 0.0001],  # as the table; contacts take the larger of each coefficient
        contype=7,
        conaffinity=7,
    )
    rot = _quat_to_mat(nominal)
    lowest = min(float(np.min(np.asarray(h.vertices) @ rot.T, axis=0)[2]) for h in hulls)
    body = spec.body(name)
    body.pos = [0.0, 0.0, 1e-3 - lowest]
    body.quat = [float(x) for x in nominal]
    body.add_freejoint()
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=round(3.0 / physics.timestep))
    q = np.asarray(d.qpos[3:7], dtype=float)
    # Remove the heading change: yaw of q * conj(nominal) about world z.
    w, x, y, z = _quat_mul(q, nominal * np.array([1.0, -1.0, -1.0, -1.0]))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    q = _quat_mul(np.array([np.cos(-yaw / 2), 0.0, 0.0, np.sin(-yaw / 2)]), q)
    q = q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)
    tilt = float(np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(q, nominal)))))))
    return q, tilt
