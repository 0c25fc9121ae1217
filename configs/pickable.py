"""Pickable model (reorientation pose -> regrasp validity): the paper's setup, Adam lr 1e-3, batch 256.

Against the shared defaults of :func:`learn.train.default_config`: a cosine-decayed learning rate. On the H100, on
the default l_shape dataset, 20 cosine epochs reached a validation AUROC of 0.951 (best at epoch 10, flat to epoch
14, then overfitting), against 0.945 for 10 constant-rate epochs on the earlier dataset; world-frame grasp inputs
gave 0.950 (no gain). See docs/BENCHMARKS.md.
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
