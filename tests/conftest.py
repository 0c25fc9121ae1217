"""Shared fixtures: worlds are compiled once per session and reused across tests."""

import functools
import warnings

import pytest

warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")


@functools.cache
def _small_pile_config():
    from sim import pile

    c = pile.default_config()
    c.n_objects = 4
    return c


@pytest.fixture(scope="session")
def small_pile_config():
    """A 4-object pile config (fast)."""
    return _small_pile_config()


@pytest.fixture(scope="session")
def small_pile(small_pile_config):
    """A settled 4-object pile (seed 3)."""
    from sim import pile

    return pile.simulate_pile(3, small_pile_config)


@pytest.fixture(scope="session")
def task_scene(small_pile):
    """A task world (I-shape gripper) on the small pile."""
    from sim import task

    return task.build_task_scene(task.Task(3, "front"), "i_shape", pile=small_pile)
