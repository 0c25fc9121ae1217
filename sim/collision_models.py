"""The Panda's collision models: the one registry, and the one way from a model's name to its :class:`CollisionModel`.

The arm collides either as the conservative capsules written into ``assets/panda/panda.xml`` (the default) or as
one convex hull per link of Franka's own collision meshes (``assets/panda/collision/``, made by ``rb assets
panda-collision``), the geometry the original ReorientBot planned with. A model travels as a
:class:`CollisionModel`: a name from a config is resolved once, where it enters (:func:`collision_model`), and the
spec is passed down; where it persists (configs, records, file names) it is the spec's ``name``. Like
:mod:`sim.grippers` it lives apart from :mod:`sim.robot`, without MuJoCo, so that argument parsers can read it.
"""

from dataclasses import dataclass

from rbcore.errors import AssetError, unknown


@dataclass(frozen=True)
class CollisionModel:
    """A collision model of the Panda's links (the gripper always collides as its own MJCF geoms).

    Attributes:
      name: Registry name ("capsules" or "meshes"); what configs, records and file names hold.
      description: One line for help texts.
    """

    name: str
    description: str


COLLISION_MODELS: dict[str, CollisionModel] = {
    "capsules": CollisionModel("capsules", "conservative capsules of public Panda models (assets/panda/panda.xml)"),
    "meshes": CollisionModel(
        "meshes", "one convex hull per link of Franka's collision meshes, as the original planned with"
    ),
}
DEFAULT_COLLISION_MODEL = "capsules"  # a name: the default of configs, which hold names


def collision_model(name: str) -> CollisionModel:
    """Looks up a collision model by name; raises AssetError listing the valid names."""
    if name not in COLLISION_MODELS:
        raise AssetError(unknown("robot collision model", name, COLLISION_MODELS))
    return COLLISION_MODELS[name]


def as_collision_model(c: CollisionModel | str) -> CollisionModel:
    """A spec as it is, a name resolved by :func:`collision_model`: for the functions that take either."""
    return c if isinstance(c, CollisionModel) else collision_model(c)


__all__ = ["COLLISION_MODELS", "DEFAULT_COLLISION_MODEL", "CollisionModel", "as_collision_model", "collision_model"]
