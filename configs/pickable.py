"""Pickable model (reorientation pose -> regrasp validity): the paper's setup, Adam lr 1e-3, batch 256."""

from ml_collections import ConfigDict

from learn import train


def get_config() -> ConfigDict:
    """The default pickable training config; see learn.train.default_config for the fields."""
    c = train.default_config()
    c.kind = "pickable"
    c.data_dir = "data/pickable"
    c.num_epochs = 10  # the default pickable dataset has 4x the reorientable samples: more steps in fewer epochs
    return c
