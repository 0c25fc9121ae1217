"""Suction as a run-time weld: grasping attaches the object touching the cup rigidly, at its current relative pose.

The world builder (:func:`sim.scene.add_objects`) gives every object instance an inactive weld equality between
``gripper/base`` and the object's body. :meth:`Suction.grasp` activates the weld of the object in contact with
the cup (if any) with the relative pose it has at that instant; :meth:`Suction.release` deactivates it.

Letting go (:meth:`Suction.letting_go`) also takes the cup's own contacts out until the gripper has moved away.
A real cup is a soft bellows that stops pulling when the vacuum goes; the simulated one is a rigid cylinder that the
weld held pressed a fraction of a millimetre into the object. Left in, the cup's stored contact force and friction
push and hold the object as it starts to topple, so a release that is meant to tip the object over (a reorientation)
came to rest on another face than the same release without the cup (see docs/BENCHMARKS.md, labels vs execution).
The rest of the gripper keeps its contacts.
"""

import contextlib
from collections.abc import Iterator

import mujoco
import numpy as np

from rbcore.geometry import pose_inv, pose_mul
from sim.scene import World

# A contact counts as touching the cup within this distance (m).
CONTACT_TOLERANCE = 2e-3


def _body_pose(d: mujoco.MjData, body: int) -> np.ndarray:
    return np.concatenate([d.xpos[body], d.xquat[body]])


class Suction:
    """Suction state of one simulation (MuJoCo C): which object instance is held, if any."""

    def __init__(self, world: World):
        if world.gripper is None:
            raise ValueError("suction needs a world with the robot and gripper")
        self.world = world
        m = world.model
        self.cup_geom = m.geom("gripper/cup").id
        self.gripper_body = m.body("gripper/base").id
        self.held: int | None = None

    def touching(self, d: mujoco.MjData) -> int | None:
        """Index of the object instance whose geom touches the cup (nearest contact), or None."""
        best, best_dist = None, CONTACT_TOLERANCE
        for c in d.contact[: d.ncon]:
            if self.cup_geom not in (c.geom1, c.geom2):
                continue
            other = c.geom2 if c.geom1 == self.cup_geom else c.geom1
            idx = self.world.object_of_geom(int(other))
            if idx >= 0 and c.dist <= best_dist:
                best, best_dist = idx, c.dist
        return best

    def grasp(self, m: mujoco.MjModel, d: mujoco.MjData) -> int | None:
        """Turns suction on: attaches the touching object at its current pose; returns its index or None."""
        mujoco.mj_forward(m, d)
        idx = self.touching(d)
        if idx is None:
            return None
        self.attach(m, d, idx)
        return idx

    def attach(self, m: mujoco.MjModel, d: mujoco.MjData, idx: int) -> None:
        """Welds instance ``idx`` to the gripper at the relative pose it has now (no contact check)."""
        eq = self.world.weld_ids[idx]
        T_world_grip = _body_pose(d, self.gripper_body)
        T_world_obj = _body_pose(d, self.world.object_bodies[idx])
        T_grip_obj = pose_mul(pose_inv(T_world_grip), T_world_obj)
        # Weld data: anchor (3) then relpose = pose of body2 in body1's frame (7), then torque scale.
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:10] = T_grip_obj
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1
        self.held = idx

    def release(self, d: mujoco.MjData) -> int | None:
        """Turns suction off; returns the index of the object that was released, or None."""
        idx = self.held
        if idx is not None:
            d.eq_active[self.world.weld_ids[idx]] = 0
        self.held = None
        return idx

    @contextlib.contextmanager
    def letting_go(self, d: mujoco.MjData) -> Iterator[int | None]:
        """Releases (yields what :meth:`release` returns) with the cup's contacts off until the block ends: move the
        gripper away inside it."""
        m = self.world.model
        g = self.cup_geom
        saved = int(m.geom_contype[g]), int(m.geom_conaffinity[g])
        m.geom_contype[g] = m.geom_conaffinity[g] = 0
        try:
            yield self.release(d)
        finally:
            m.geom_contype[g], m.geom_conaffinity[g] = saved
