"""Reorientable model (grasp, reorientation pose -> graspable/placable/reorientable + trajectory length)."""

from ml_collections import ConfigDict

from learn import train


def get_config() -> ConfigDict:
    """The default reorientable training config; see learn.train.default_config for the fields."""
    c = train.default_config()
    c.kind = "reorientable"
    c.data_dir = "data/reorientable"
    return c
