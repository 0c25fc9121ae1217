"""reorientbot's foundation: what every floor above shares, in numpy and the standard library only.

No MuJoCo, JAX or other package of this repository is imported here (``lint-imports`` checks it): ``sim``,
``plan``, ``learn`` and the ``rb`` application all build on this package.

- :mod:`rbcore.geometry`: rigid-body geometry (poses, quaternions, transforms).
- :mod:`rbcore.world`: the constants of the task's world (pile centre, heightmap grid).
- :mod:`rbcore.dataset`: the on-disk format of the learned scorers' labelled datasets, and its writer.
- :mod:`rbcore.dataset_loader`: the streaming loader that batches a dataset split for training.
- :mod:`rbcore.errors`: the one exception hierarchy.
- :mod:`rbcore.paths`, :mod:`rbcore.version`: data folders and the code version recorded in artefacts.

Pose convention (project-wide): ``pose: (7,) [x, y, z, qw, qx, qy, qz]`` -- position in metres followed by a
unit quaternion in MuJoCo's (w, x, y, z) order. Names say which frame maps to which: ``T_world_obj`` is the
pose of the object frame expressed in the world frame. Homogeneous matrices are (4, 4).
"""

__version__ = "0.1.0"  # the reorientbot distribution's version (pyproject.toml)
