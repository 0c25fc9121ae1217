"""The suction grippers: the one registry, and the one way from a gripper's name to its :class:`GripperSpec`.

A gripper travels as a :class:`GripperSpec`: a name from a command line or a config is resolved once, where it
enters (:func:`gripper`, or :func:`as_gripper` where a spec or a name is accepted), and the spec is passed down.
Where a gripper persists (JSON records, dataset manifests, ``scorer.json``, config fields, file names) it is the
spec's ``name``. It lives apart from :mod:`sim.robot`, without MuJoCo, so that argument parsers (``rb bench``) can
read the registry without importing the simulator; import it from here.
"""

from dataclasses import dataclass

from rbcore.errors import AssetError, unknown


@dataclass(frozen=True)
class GripperSpec:
    """A suction gripper variant.

    Attributes:
      name: Registry name ("i_shape" or "l_shape"); what records, manifests and file names hold.
      mjcf: File name under ``assets/panda/``.
      description: One line for help texts.
    """

    name: str
    mjcf: str
    description: str


GRIPPERS: dict[str, GripperSpec] = {
    "i_shape": GripperSpec("i_shape", "gripper_i.xml", "straight suction gripper, cup on the flange axis"),
    "l_shape": GripperSpec("l_shape", "gripper_l.xml", "offset suction gripper, cup 72 mm off the flange axis"),
}
DEFAULT_GRIPPER = "i_shape"  # a name: the default of command lines and configs, which hold names


def gripper(name: str) -> GripperSpec:
    """Looks up a gripper by name; raises AssetError listing the valid names."""
    if name not in GRIPPERS:
        raise AssetError(unknown("gripper", name, GRIPPERS))
    return GRIPPERS[name]


def as_gripper(g: GripperSpec | str) -> GripperSpec:
    """A spec as it is, a name resolved by :func:`gripper`: for the functions that take either."""
    return g if isinstance(g, GripperSpec) else gripper(g)


__all__ = ["DEFAULT_GRIPPER", "GRIPPERS", "GripperSpec", "as_gripper", "gripper"]
