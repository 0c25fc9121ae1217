"""Pickable model (reorientation pose -> regrasp validity): the paper's setup, Adam lr 1e-3, batch 256.

Against the shared defaults of :func:`learn.train.default_config`: 20 epochs with a cosine-decayed learning rate,
which scored better on validation than 10 constant-rate epochs (the best epoch is exported, as the run overfits
after it); the world-frame grasp inputs that help the reorientable model do not help here, so they stay off. See
docs/BENCHMARKS.md, "Pickable: a cosine schedule".
"""

from ml_collections import ConfigDict

from learn import train


def get_config() -> ConfigDict:
    """The default pickable training config; see learn.train.default_config for the fields."""
    c = train.default_config()
    c.kind = "pickable"
    c.data_dir = "data/pickable"
    c.num_epochs = 20
    c.lr_schedule = "cosine"
    return c
