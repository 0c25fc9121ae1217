"""The settle-engine interface and registry: names, errors, and the MuJoCo C engines against their functions.

The MJX engine through the interface is tested in tests/test_settle_engine.py, beside its one compiled program; the
Warp engine in tests/test_settle_warp.py (here: what selecting it says where warp-lang is missing).
"""

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields, replace

import numpy as np
import pytest
from ml_collections import ConfigDict

from rbcore.errors import ConfigError
from sim import drops, planar, settle_engines
from sim.settle import DROP_SETTLE

CLASS = "036_wood_block"  # the cheapest class to simulate


def _config(name: str, **top) -> ConfigDict:
    c = settle_engines.default_config()
    c.name = name
    for k, v in top.items():
        setattr(c, k, v)
    return c


def _assert_same(a: drops.DropResult, b: drops.DropResult) -> None:
    for f in fields(drops.DropResult):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


@pytest.fixture(scope="module")
def poses() -> np.ndarray:
    return drops.random_drop_poses(CLASS, 5, np.random.default_rng(3))


def test_registry_names_engines_and_their_physics():
    assert settle_engines.NAMES == ("c", "mjx", "planar", "warp")
    assert settle_engines.default_physics("c").to_dict() == drops.default_config().to_dict()
    for name in ("mjx", "planar", "warp"):
        assert settle_engines.default_physics(name).to_dict() == drops.batched_config().to_dict()
    for call in (
        lambda: settle_engines.make_engine(_config("bullet")),
        lambda: settle_engines.default_physics("bullet"),
    ):
        with pytest.raises(ConfigError, match=r"unknown settle engine 'bullet'; known: c, mjx, planar, warp"):
            call()


def test_c_engine_is_settle_c(poses):
    engine = settle_engines.make_engine()
    assert engine.name == "c" and not engine.batched
    assert engine.physics.to_dict() == drops.default_config().to_dict()
    _assert_same(engine.settle(CLASS, poses), drops.settle_c(CLASS, poses))
    # Another physics and settle test from the config; with an executor, the drops split into chunks, in order.
    c = _config("c", physics=drops.batched_config(), chunks=3)
    c.params.horizon = 1.0
    ref = drops.settle_c(CLASS, poses, replace(DROP_SETTLE, horizon=1.0), drops.batched_config())
    _assert_same(settle_engines.make_engine(c).settle(CLASS, poses), ref)
    with ThreadPoolExecutor(2) as pool:
        _assert_same(settle_engines.make_engine(c, executor=pool).settle(CLASS, poses), ref)


def test_planar_engine_is_settle_planar(poses):
    moved = np.repeat(poses[:2], 3, axis=0)
    moved[:, :2] += np.random.default_rng(0).uniform(-0.05, 0.05, (len(moved), 2))  # 2 planar groups of 3
    engine = settle_engines.make_engine(_config("planar"))
    assert isinstance(engine, settle_engines.PlanarEngine) and not engine.batched
    ref = planar.settle_planar(CLASS, moved)
    _assert_same(engine.settle(CLASS, moved), ref.result)
    assert engine.classes is not None and len(engine.classes) == len(ref.classes) == 2
    with pytest.raises(ConfigError, match="table_type 'plane'"):  # refused when built, before any drop
        settle_engines.make_engine(_config("planar", physics=drops.default_config()))


def test_the_batched_engines_refuse_an_executor():
    with ThreadPoolExecutor(1) as pool:
        for name in ("mjx", "warp"):
            with pytest.raises(ConfigError, match="no executor"):
                settle_engines.make_engine(_config(name), executor=pool)


def test_the_warp_engine_without_warp_says_how_to_install_it(monkeypatch):
    """Where warp-lang is missing (here: hidden), selecting the Warp engine names the extra to install."""
    import sim

    monkeypatch.setitem(sys.modules, "warp", None)  # `import warp` now raises ModuleNotFoundError
    monkeypatch.delitem(sys.modules, "sim.settle_warp", raising=False)
    monkeypatch.delattr(sim, "settle_warp", raising=False)
    with pytest.raises(ConfigError, match=r"warp-lang: pip install 'reorientbot\[warp\]'"):
        settle_engines.make_engine(_config("warp"))


def test_the_c_engines_do_not_import_jax_or_warp():
    code = (
        "import sys\n"
        "from sim import settle_engines as s\n"
        "for name in ('c', 'planar'):\n"
        "    c = s.default_config(); c.name = name; s.make_engine(c)\n"
        "assert 'jax' not in sys.modules, 'jax imported'\n"
        "assert 'warp' not in sys.modules, 'warp imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
