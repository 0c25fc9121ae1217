"""Reorientable model (grasp, reorientation pose -> graspable/placable/reorientable + trajectory length).

Against the shared defaults of :func:`learn.train.default_config`: 60 epochs with a cosine-decayed learning rate, and
the world-frame grasp point and suction axis as extra inputs (``model.grasp_world``). Each raised the validation
AUROC of the reorientable head over the one before (the inputs mostly through the placable head: where the gripper
goes in the world); see docs/BENCHMARKS.md, "Longer runs and world-frame grasp inputs".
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
