"""Pictures: MuJoCo's offscreen renderer for scenes, and colour-mapped PNGs for heightmaps, depth and masks.

Rendering needs an OpenGL backend. Headless machines use EGL (``MUJOCO_GL=egl``, which :mod:`sim` picks when
``MUJOCO_GL`` is unset) or OSMesa (``MUJOCO_GL=osmesa``); without one, :func:`render_scene` raises RenderError
that says how to install one. The ray-cast images (:mod:`sim.raycast`) need no OpenGL.

MuJoCo is imported where a scene is rendered, not with this module: the ``rb`` parser lists :data:`VIEWS`, and
``rb --help`` must work where MuJoCo cannot load (``MUJOCO_GL`` naming a backend that is not installed).
"""

from __future__ import annotations

import contextlib
import importlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from PIL import Image

from rbcore.errors import RenderError
from rbcore.world import PILE_CENTER_XY
from sim import INSTALL_HINT

if TYPE_CHECKING:
    import mujoco


class View(NamedTuple):
    """A named free camera: what it looks at and from where, and whether the robot is drawn."""

    lookat: tuple[float, float, float]  # m, world
    distance: float  # m
    azimuth: float  # deg
    elevation: float  # deg
    robot: bool = True


VIEWS: dict[str, View] = {
    "overview": View((0.3, 0.15, 0.3), 2.4, 130.0, -30.0),
    # The pile close-up looks down from the side away from the robot and stays within the table; the robot is left
    # out. Seen from beside the pile, the robot's base stood at the picture's edge, the space past the table's far
    # corner showed black, and the arm (at home, or above the pile at the pipeline's start) threw its shadows over
    # the table and the pile.
    "pile": View((*PILE_CENTER_XY, 0.05), 0.8, 180.0, -75.0, robot=False),
    "shelf": View((0.2, 0.55, 0.72), 1.3, 145.0, -15.0),
}


def _sync_gl_backend() -> None:
    """Makes MuJoCo's GL context module follow ``MUJOCO_GL`` even if mujoco was imported before it was set."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:
        return
    if getattr(gl_context, "_MUJOCO_GL", None) != os.environ.get("MUJOCO_GL", "").lower().strip():
        importlib.reload(gl_context)


def render_scene(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    view: str = "overview",
    width: int = 960,
    height: int = 720,
    show_collision: bool = False,
) -> np.ndarray:
    """Renders the scene from a named view to an (height, width, 3) uint8 image.

    Visual geoms (group 2) and static scenery (group 0) are shown; the robot is shown where the view draws it: its
    links as their visual meshes (group 1, :mod:`sim.panda_visual`; their collision geoms, group 4, only with
    ``show_collision``), or as their collision geoms (group 3) where the meshes are not built, and the gripper
    (group 3). Object collision hulls (also group 3) are shown only with ``show_collision``.
    """
    with scene_renderer(m, view, width, height, show_collision) as draw:
        return draw(d)


@contextlib.contextmanager
def scene_renderer(
    m: mujoco.MjModel,
    view: str = "overview",
    width: int = 960,
    height: int = 720,
    show_collision: bool = False,
    shadows: bool = True,
) -> Iterator[Callable[[mujoco.MjData], np.ndarray]]:
    """:func:`render_scene`'s renderer kept open for many pictures of one model (the frames of a video): yields
    ``draw(d) -> (height, width, 3) uint8``; the GL context is made once, not per picture. ``shadows=False``
    draws without the lights' shadow maps (on a CPU renderer they cost most of a picture's time)."""
    import mujoco

    from sim.panda_visual import LINK_COLLISION_GROUP, VISUAL_GROUP
    from sim.robot import OBJECT_BITS, ROBOT_BITS

    if view not in VIEWS:
        raise RenderError(f"unknown view {view!r}; known: {', '.join(VIEWS)}")
    v = VIEWS[view]
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = v.lookat
    cam.distance, cam.azimuth, cam.elevation = v.distance, v.azimuth, v.elevation
    opt = mujoco.MjvOption()
    shown = {0: True, 2: True, 3: True, VISUAL_GROUP: v.robot, LINK_COLLISION_GROUP: v.robot and show_collision}
    opt.geomgroup[:] = [shown.get(group, False) for group in range(len(opt.geomgroup))]
    _sync_gl_backend()
    try:
        renderer = mujoco.Renderer(m, height=height, width=width)
    except Exception as e:  # the GL backends raise a variety of types
        raise RenderError(
            f"no OpenGL backend for MuJoCo's renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}; {INSTALL_HINT}"
        ) from e
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
    # Object hulls and the robot share group 3; what is not shown is made transparent for the picture only (a geom
    # of alpha 0 is not drawn and casts no shadow).
    group3 = m.geom_group == 3
    hide = group3 & (m.geom_contype == OBJECT_BITS[0]) & (not show_collision)
    hide |= group3 & (m.geom_contype == ROBOT_BITS[0]) & (not v.robot)
    hidden = np.flatnonzero(hide)
    saved = m.geom_rgba[hidden].copy()
    m.geom_rgba[hidden, 3] = 0.0

    def draw(d: mujoco.MjData) -> np.ndarray:
        renderer.update_scene(d, camera=cam, scene_option=opt)
        return renderer.render().copy()

    try:
        yield draw
    finally:
        m.geom_rgba[hidden] = saved
        renderer.close()


def colormap(values: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """Maps an (h, w) array to (h, w, 3) uint8 with a perceptually ordered blue-green-yellow ramp; NaN -> black."""
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    lo = np.nanmin(v[finite]) if vmin is None and finite.any() else (vmin or 0.0)
    hi = np.nanmax(v[finite]) if vmax is None and finite.any() else (vmax if vmax is not None else 1.0)
    t = np.clip(np.nan_to_num((v - lo) / max(hi - lo, 1e-12)), 0.0, 1.0)
    stops = np.array(
        [[0.27, 0.0, 0.33], [0.23, 0.32, 0.55], [0.13, 0.57, 0.55], [0.37, 0.79, 0.38], [0.99, 0.91, 0.14]]
    )
    pos = t * (len(stops) - 1)
    i = np.minimum(pos.astype(int), len(stops) - 2)
    f = (pos - i)[..., None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    rgb[~finite] = 0.0
    return (rgb * 255).astype(np.uint8)


def mask_image(instance: np.ndarray, highlight: int | None = None) -> np.ndarray:
    """(h, w, 3) uint8 picture of an instance map (-1 = background); ``highlight`` is drawn white."""
    rng = np.random.default_rng(0)
    palette = (rng.uniform(0.2, 0.9, (max(int(instance.max()) + 1, 1), 3)) * 255).astype(np.uint8)
    img = np.zeros((*instance.shape, 3), dtype=np.uint8)
    fg = instance >= 0
    img[fg] = palette[instance[fg]]
    if highlight is not None:
        img[instance == highlight] = 255
    return img


def save_png(image: np.ndarray, path: Path, scale: int = 1) -> Path:
    """Writes a uint8 (h, w, 3) or (h, w) image to PNG, optionally upscaled by an integer factor."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = Image.fromarray(np.asarray(image))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.Resampling.NEAREST)
    img.save(path)
    return path
