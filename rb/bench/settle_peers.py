"""Settles/s of the CPU engines on the same drops: MuJoCo C (one process) and PyBullet (one core).

PyBullet (the engine of the original work) is a benchmark peer only, never a dependency of the project: install
it by hand first (``pip install pybullet==3.2.7``). Each class is dropped ``--n`` times from the same poses
(:func:`sim.drops.random_drop_poses`, seed 0). PyBullet runs the original protocol (480 steps of 1/240 s, i.e.
a fixed 2 s) and, for a like-for-like comparison, the window settle test; MuJoCo C runs the window test
(:func:`sim.drops.settle_c`). Resting faces are compared between the engines.
"""

import time

from rb.bench.registry import progress


def _pybullet_body(p, class_name: str) -> tuple[int, int]:
    """A PyBullet multibody of the class's convex hulls (one fixed link per extra hull); returns (body, n_hulls)."""
    import numpy as np
    import trimesh

    from sim import objects

    o = objects.load(class_name)
    hulls = [np.asarray(trimesh.load_mesh(str(h)).vertices) for h in o.hull_paths]
    shapes = [p.createCollisionShape(p.GEOM_MESH, vertices=h.tolist()) for h in hulls]
    inertia = np.asarray(o.meta["inertia"][:3])
    body = p.createMultiBody(
        baseMass=o.mass,
        baseCollisionShapeIndex=shapes[0],
        baseInertialFramePosition=[0, 0, 0],
        linkMasses=[1e-6] * (len(shapes) - 1),
        linkCollisionShapeIndices=shapes[1:],
        linkVisualShapeIndices=[-1] * (len(shapes) - 1),
        linkPositions=[[0, 0, 0]] * (len(shapes) - 1),
        linkOrientations=[[0, 0, 0, 1]] * (len(shapes) - 1),
        linkInertialFramePositions=[[0, 0, 0]] * (len(shapes) - 1),
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * (len(shapes) - 1),
        linkParentIndices=[0] * (len(shapes) - 1),
        linkJointTypes=[p.JOINT_FIXED] * (len(shapes) - 1),
        linkJointAxis=[[0, 0, 1]] * (len(shapes) - 1),
    )
    p.changeDynamics(body, -1, localInertiaDiagonal=inertia.tolist(), lateralFriction=0.7)
    for link in range(len(shapes) - 1):
        p.changeDynamics(body, link, lateralFriction=0.7)
    return body, len(shapes)


def _wxyz(q_xyzw):
    import numpy as np

    return np.array([q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]])


def bench_pybullet(class_name: str, poses, window_test: bool) -> tuple:
    """(settles/s, final poses (n, 7)) with PyBullet in DIRECT mode on one core (``poses``: (n, 7) drops)."""
    import numpy as np
    import pybullet as p

    from sim.settle import SettleParams, WindowSettle

    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(1.0 / 240.0)
        plane = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE))
        p.changeDynamics(plane, -1, lateralFriction=0.7)
        body, _ = _pybullet_body(p, class_name)
        out = np.zeros((len(poses), 7))
        params = SettleParams()
        steps_per_window = round(params.window * 240)
        t = time.perf_counter()
        for i, pose in enumerate(poses):
            q = pose[3:]
            p.resetBasePositionAndOrientation(body, pose[:3].tolist(), [q[1], q[2], q[3], q[0]])
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])
            if window_test:
                tracker = WindowSettle(1, params)
                tracker.update(pose[None])
                for _ in range(round(params.horizon / params.window)):
                    for _ in range(steps_per_window):
                        p.stepSimulation()
                    pos, orn = p.getBasePositionAndOrientation(body)
                    if tracker.update(np.concatenate([pos, _wxyz(orn)])[None])[0]:
                        break
            else:
                for _ in range(480):
                    p.stepSimulation()
            pos, orn = p.getBasePositionAndOrientation(body)
            out[i] = np.concatenate([pos, _wxyz(orn)])
        return len(poses) / (time.perf_counter() - t), out
    finally:
        p.disconnect(cid)


def bench_settle_peers(n: int, classes: list[str] | None) -> dict:
    """Per class (None: the target classes): ``n`` drops settled by MuJoCo C and PyBullet, settles/s and agreement."""
    import numpy as np

    from rbcore.errors import ConfigError
    from sim import drops, objects

    try:
        import pybullet  # noqa: F401
    except ImportError:
        raise ConfigError("settle-peers needs PyBullet, a benchmark peer only: pip install pybullet==3.2.7") from None
    result: dict = {"n": n, "per_class": {}}
    for name in classes or objects.TARGET_CLASSES:
        poses = drops.random_drop_poses(name, n, np.random.default_rng(0))
        t = time.perf_counter()
        ref = drops.settle_c(name, poses)
        c_rate = n / (time.perf_counter() - t)
        pb_rate, pb_poses = bench_pybullet(name, poses, window_test=False)
        pbw_rate, _ = bench_pybullet(name, poses, window_test=True)
        row = {
            "mujoco_c_window_settles_per_s": round(c_rate, 1),
            "mujoco_c_mean_time_to_rest_s": round(float(ref.time_to_rest.mean()), 3),
            "pybullet_480_steps_settles_per_s": round(pb_rate, 1),
            "pybullet_window_settles_per_s": round(pbw_rate, 1),
            "face_agreement_pybullet_vs_mujoco": round(
                float(np.mean(drops.resting_face(pb_poses) == drops.resting_face(ref.poses))), 4
            ),
        }
        result["per_class"][name] = row
        progress(name, row)
    return result
