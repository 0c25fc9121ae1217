"""The simulated world: robot, grippers, objects, scenes, perception stand-ins and settle simulation."""

import os

# Offscreen rendering on a headless machine needs EGL, chosen before MuJoCo's GL context module is first used.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"
