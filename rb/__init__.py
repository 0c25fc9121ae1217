"""reorientbot: learned object reorientation for specific-posed placement.

Pose convention (project-wide): ``pose: (7,) [x, y, z, qw, qx, qy, qz]`` -- position in metres followed by a
unit quaternion in MuJoCo's (w, x, y, z) order. Names say which frame maps to which: ``T_world_obj`` is the
pose of the object frame expressed in the world frame. Homogeneous matrices are (4, 4).
"""

from rb.errors import RbError

__version__ = "0.1.0"

__all__ = ["RbError", "__version__"]
