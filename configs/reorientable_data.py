"""The reorientable dataset: (grasp in the pile, candidate) pairs; train / val / test split by pile."""

from ml_collections import ConfigDict

from rb import datagen


def get_config() -> ConfigDict:
    """The default reorientable-data config; see rb.datagen.default_reorientable_config for the fields."""
    return datagen.default_reorientable_config()
