"""The Franka Panda and its suction grippers: constants, the DH reference model, and the MJCF spec builder.

The MJCF files under ``assets/panda/`` are the source of truth for the simulated robot; the DH table here is the
vendor's kinematic model, used as the reference the MJCF is tested against and by code that needs closed-form
forward kinematics without a MuJoCo model.
"""

import mujoco
import numpy as np

from rbcore.paths import panda_dir
from sim import panda_collision
from sim.collision_models import COLLISION_MODELS, DEFAULT_COLLISION_MODEL, CollisionModel
from sim.grippers import DEFAULT_GRIPPER, GRIPPERS, GripperSpec

N_JOINTS = 7
GRIPPER_PREFIX = "gripper/"  # names of the gripper's bodies and geoms in the world (attached to the flange)
HOME_Q = np.array([0.0, -np.pi / 4, 0.0, -np.pi / 2, 0.0, np.pi / 4, np.pi / 4])

# Vendor modified-DH parameters (Craig): rows (a, d, alpha) for joints 1..7 and the flange.
DH_TABLE = np.array(
    [
        [0.0, 0.333, 0.0],
        [0.0, 0.0, -np.pi / 2],
        [0.0, 0.316, np.pi / 2],
        [0.0825, 0.0, np.pi / 2],
        [-0.0825, 0.384, -np.pi / 2],
        [0.0, 0.0, np.pi / 2],
        [0.088, 0.0, np.pi / 2],
        [0.0, 0.107, 0.0],
    ]
)
JOINT_LIMITS = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ]
)

# Collision bits shared by every model of the project: (contype, conaffinity).
ROBOT_BITS = (1, 6)
OBJECT_BITS = (2, 7)
STATIC_BITS = (4, 3)


def dh_transforms(q: np.ndarray) -> np.ndarray:
    """World-frame (4, 4) transforms of links 1..7 and the flange for joint angles q: (7,); returns (8, 4, 4)."""
    q = np.asarray(q, dtype=float)
    if q.shape != (N_JOINTS,):
        raise ValueError(f"q must have shape (7,), got {q.shape}")
    T = np.eye(4)
    out = np.empty((8, 4, 4))
    thetas = np.append(q, 0.0)
    for i, ((a, d, alpha), theta) in enumerate(zip(DH_TABLE, thetas, strict=True)):
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        step = np.array(
            [
                [ct, -st, 0.0, a],
                [st * ca, ct * ca, -sa, -d * sa],
                [st * sa, ct * sa, ca, d * ca],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ step
        out[i] = T
    return out


def dh_flange(q: np.ndarray) -> np.ndarray:
    """(4, 4) pose of the flange in the robot base frame by the DH model."""
    return dh_transforms(q)[-1]


# How each collision model turns the parsed panda.xml (capsules as written) into its own.
_COLLISION_EDITS = {
    "capsules": lambda panda: None,
    "meshes": panda_collision.use_link_hulls,
}


def robot_spec(
    g: GripperSpec = GRIPPERS[DEFAULT_GRIPPER],
    collision: CollisionModel = COLLISION_MODELS[DEFAULT_COLLISION_MODEL],
) -> mujoco.MjSpec:
    """A world spec holding the Panda (prefix ``panda/``) with gripper ``g`` (prefix ``gripper/``) on its flange.

    The robot base is at the world origin. Sites: ``panda/flange`` and ``gripper/tcp`` (z = suction axis);
    the suction surface geom is ``gripper/cup``; the gripper root body is ``gripper/base``. ``collision`` picks
    the links' collision geometry (:mod:`sim.collision_models`): the capsules ``panda/link<i>_c<k>``, or the
    hulls ``panda/link<i>_hull`` with the capsules kept as mass carriers only (:mod:`sim.panda_collision`);
    masses, inertias and kinematics are the same under both.
    """
    world = mujoco.MjSpec()
    world.modelname = f"panda_{g.name}"
    world.compiler.autolimits = True
    panda = mujoco.MjSpec.from_file(str(panda_dir() / "panda.xml"))
    _COLLISION_EDITS[collision.name](panda)
    world.attach(panda, prefix="panda/", frame=world.worldbody.add_frame())
    flange = world.body("panda/flange")
    world.attach(mujoco.MjSpec.from_file(str(panda_dir() / g.mjcf)), prefix=GRIPPER_PREFIX, frame=flange.add_frame())
    return world


def joint_qpos_adr(m: mujoco.MjModel) -> np.ndarray:
    """qpos addresses (7,) of the Panda joints in a compiled model."""
    return np.array([m.jnt_qposadr[m.joint(f"panda/joint{i + 1}").id] for i in range(N_JOINTS)])


def joint_dof_adr(m: mujoco.MjModel) -> np.ndarray:
    """qvel addresses (7,) of the Panda joints in a compiled model."""
    return np.array([m.jnt_dofadr[m.joint(f"panda/joint{i + 1}").id] for i in range(N_JOINTS)])


def max_velocity(m: mujoco.MjModel) -> np.ndarray:
    """Joint velocity limits (7,) rad/s, read from the model's custom numeric ``panda/max_velocity``."""
    return np.array(m.numeric("panda/max_velocity").data, dtype=float)


def actuator_ids(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Ids of the position (7,) and velocity (7,) servos."""
    pos = np.array([m.actuator(f"panda/pos{i + 1}").id for i in range(N_JOINTS)])
    vel = np.array([m.actuator(f"panda/vel{i + 1}").id for i in range(N_JOINTS)])
    return pos, vel
