"""The simulated world: robot, grippers, objects, scenes, perception stand-ins and settle simulation."""

import ctypes.util
import os

# Offscreen rendering on a headless machine needs EGL; choose it before MuJoCo's GL module is first imported, but
# only where libEGL exists (with MUJOCO_GL=egl and no libEGL, `import mujoco` itself fails).
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and ctypes.util.find_library("EGL"):
    os.environ["MUJOCO_GL"] = "egl"
