"""MuJoCo XLA (``mujoco.mjx``) for the project, imported with its import-time prints sent to stderr.

Importing mjx prints "Failed to import warp: ..." (its optional Warp backend, not installed here) on stdout, where
``rb`` commands print their JSON; imported through this module, the lines go to stderr and stdout stays parseable.
Import ``mjx`` from here (``from sim.mjx_import import mjx``), never from ``mujoco`` directly.
"""

import contextlib
import sys

with contextlib.redirect_stdout(sys.stderr):
    from mujoco import mjx

__all__ = ["mjx"]
