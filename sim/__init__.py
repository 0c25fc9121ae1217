"""The simulated world: robot, grippers, objects, scenes, perception stand-ins and settle simulation."""

import ctypes.util
import os

# Offscreen rendering on a headless machine needs EGL; choose it before MuJoCo's GL module is first imported, but
# only where libEGL exists (with MUJOCO_GL=egl and no libEGL, `import mujoco` itself fails).
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and ctypes.util.find_library("EGL"):
    os.environ["MUJOCO_GL"] = "egl"

INSTALL_HINT = (
    "install an OpenGL backend, e.g. `apt-get install libegl1 libgl1` (EGL, then MUJOCO_GL=egl) or "
    "`apt-get install libosmesa6` (software, then MUJOCO_GL=osmesa); on a desktop, MUJOCO_GL=glfw"
)

_GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}


def gl_backend_problem() -> str | None:
    """Why ``import mujoco`` would fail here, with the install hint; None where nothing is known to be wrong.

    ``MUJOCO_GL`` naming a headless backend whose library is missing makes MuJoCo's import itself fail, deep in
    PyOpenGL (``'NoneType' object has no attribute 'glGetError'``); ``rb`` asks this first and says why instead.
    """
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    library = _GL_LIBRARIES.get(backend)
    if library is None or ctypes.util.find_library(library):
        return None
    return f"MUJOCO_GL={backend}, but lib{library} is not installed and MuJoCo cannot load without it; {INSTALL_HINT}"
