"""Reorientable model (grasp, reorientation pose -> graspable/placable/reorientable + trajectory length).

Against the shared defaults of :func:`learn.train.default_config`: 60 epochs with a cosine-decayed learning rate, and
the world-frame grasp point and suction axis as extra inputs (``model.grasp_world``). On the H100, on the default
l_shape dataset, each was worth more than the last: validation AUROC of the reorientable head 0.876 (20 epochs,
constant rate), 0.913 (60 cosine), 0.926 (60 cosine + grasp_world); see docs/BENCHMARKS.md.
"""

from ml_collections import ConfigDict

from learn import train


def get_config() -> ConfigDict:
    """The default reorientable training config; see learn.train.default_config for the fields."""
    c = train.default_config()
    c.kind = "reorientable"
    c.data_dir = "data/reorientable"
    c.num_epochs = 60
    c.lr_schedule = "cosine"
    c.model.grasp_world = True
    return c
