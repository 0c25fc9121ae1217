"""Scene renders: the pile close-up shows the pile on the table, with no dark shapes over its edges.

Rendering needs an OpenGL backend (EGL or OSMesa); without one these tests are skipped.
"""

import numpy as np
import pytest
from PIL import Image

from rb import cli, pipeline
from rbcore.errors import RenderError
from sim import render


def _render_or_skip(m, d, view):
    try:
        return render.render_scene(m, d, view, width=480, height=360)
    except RenderError as e:
        pytest.skip(f"no OpenGL backend: {e}")


def _dark_border_share(image: np.ndarray) -> float:
    """Share of the pixels in the outer twentieth of each side darker than 0.6 x their median brightness."""
    lum = image.astype(float).mean(-1)
    k = max(1, lum.shape[0] // 20)
    border = np.zeros(lum.shape, bool)
    border[:k] = border[-k:] = True
    border[:, :k] = border[:, -k:] = True
    b = lum[border]
    return float((b < 0.6 * np.median(b)).mean())


def test_the_pile_close_up_of_rb_show_has_no_dark_shapes_over_its_edges(task_scene, tmp_path, capsys):
    # Seen from beside the pile, the robot's base stood at the right edge, the space past the table's corner showed
    # black at the top left and the arm's shadows lay over the bottom right: 11 % of the border was dark.
    _render_or_skip(task_scene.world.model, task_scene.new_data(), "pile")
    assert cli.main(["show", "--task", "1000:front", "--views", "pile", "--out", str(tmp_path)]) == 0
    image = np.asarray(Image.open(tmp_path / "scene_pile.png").convert("RGB"))
    assert _dark_border_share(image) < 0.01


def test_the_pile_close_up_is_the_same_wherever_the_arm_is(task_scene):
    # At the start of `rb run` (its first picture is this close-up) the arm stands above the pile, and its shadow
    # lay over the pile and the picture's edge.
    m = task_scene.world.model
    home = _render_or_skip(m, task_scene.new_data(), "pile")
    start = _render_or_skip(m, task_scene.new_data(pipeline.start_configuration(task_scene.gripper)), "pile")
    assert _dark_border_share(start) < 0.01
    np.testing.assert_array_equal(start, home)
