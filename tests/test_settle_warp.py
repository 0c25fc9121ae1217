"""The MuJoCo Warp settle engine on Warp's CPU device: against MuJoCo C, continuous batching, tail stages, graphs.

Skips where warp-lang is missing (tests/test_settle_engines.py checks what selecting the engine says then). The
first run on a machine compiles Warp's kernels (~40 s on 2 cores, kept in Warp's cache); the engine of each class
is built once per module.

On Warp's CPU device each world's arithmetic does not depend on the other worlds, on its slot or on the stage it
runs in, so the batching tests compare results exactly (on a GPU, contacts are gathered in the order the threads
reach them, and only the statistics would be comparable).
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields

import numpy as np
import pytest
from ml_collections import ConfigDict

from rbcore.errors import AssetError, ConfigError
from sim import drops, settle_engines
from sim.settle import DROP_SETTLE, SettleParams

pytest.importorskip("warp", reason="warp-lang is not installed (pip install 'reorientbot[warp]')")

CLASSES = ("036_wood_block", "003_cracker_box")  # the cheapest class to simulate, and the issue's benchmark class
N_DROPS = 12
SLOTS = 4  # 12 drops through 4 slots: every slot is refilled at least twice
FACE_AGREEMENT = 0.8  # 10 of 12: float32 against float64 tips a drop near a tipping point either way (11/12 seen)
# A drop resting on the same face as in MuJoCo C rests at the same height, to the settle test's resolution: a drop
# is stopped once it moved less than pos_tol over one quiet window (sim.settle.DROP_SETTLE), so a slow rock may go
# on by up to that much (1.2e-4 m seen); the faces of these objects lie centimetres apart in height.
SAME_FACE_HEIGHT = DROP_SETTLE.pos_tol


def _poses(class_name: str, n: int, seed: int) -> np.ndarray:
    return drops.random_drop_poses(class_name, n, np.random.default_rng(seed))


def _config(**warp) -> ConfigDict:
    c = settle_engines.default_config()
    c.name = "warp"
    c.warp.device = "cpu"
    c.warp.batch, c.warp.queue, c.warp.tail_shrink = SLOTS, N_DROPS, 1
    for k, v in warp.items():
        setattr(c.warp, k, v)
    return c


def _assert_same(a: drops.DropResult, b: drops.DropResult) -> None:
    for f in fields(drops.DropResult):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


@pytest.fixture(scope="module")
def warp_engine():
    """The Warp engine of the registry on the CPU device: 4 slots, queues of 12 drops, no tail stages."""
    engine = settle_engines.make_engine(_config())
    assert isinstance(engine, settle_engines.WarpEngine)
    return engine


@pytest.fixture(scope="module")
def settled(warp_engine):
    """Per class: the N_DROPS drops (seed 0) settled by the Warp engine and by MuJoCo C, on the same physics."""
    out = {}
    for name in CLASSES:
        poses = _poses(name, N_DROPS, seed=0)
        ref = drops.settle_c(name, poses, config=drops.batched_config())
        out[name] = (poses, warp_engine.settle(name, poses), ref)
    return out


def test_warp_engine_through_the_interface(warp_engine, settled):
    """settle(class, poses) goes through the class's one engine (the batched physics, the config's slots and
    queue), whatever the count: the results of calling that engine directly."""
    from sim import settle_warp

    name = CLASSES[0]
    engine = warp_engine.for_class(name)
    assert warp_engine.name == "warp" and warp_engine.batched
    assert warp_engine.physics.to_dict() == drops.batched_config().to_dict()
    assert isinstance(engine, settle_warp.SettleEngine) and warp_engine.for_class(name) is engine
    assert engine.batch == SLOTS and engine.stages == [SLOTS] and str(engine.device) == "cpu"
    assert engine.compile(N_DROPS) == 0.0  # prepared once, for the queue
    poses = _poses(name, 5, seed=4)  # fewer drops than the queue: padded into the same buffers and graphs
    _assert_same(warp_engine.settle(name, poses), engine.settle(poses, queue=N_DROPS))
    assert len(warp_engine.settle(name, np.zeros((0, 7)))) == 0


@pytest.mark.parametrize("name", CLASSES)
def test_warp_agrees_with_mujoco_c(settled, name):
    poses, got, ref = settled[name]
    assert ref.settled.all() and got.settled.all()
    assert not got.left_table.any() and not got.timed_out.any()
    same = drops.resting_face(got.poses) == drops.resting_face(ref.poses)
    assert same.mean() >= FACE_AGREEMENT, f"resting face agrees for {same.mean():.0%} of drops"
    np.testing.assert_allclose(got.poses[same, 2], ref.poses[same, 2], atol=SAME_FACE_HEIGHT)
    np.testing.assert_allclose(np.linalg.norm(got.poses[:, 3:], axis=1), 1.0, atol=1e-5)
    # Results come back in the poses' order: each final pose is near its own release point.
    assert np.all(np.linalg.norm(got.poses[:, :2] - poses[:, :2], axis=1) < 0.15)
    # Decisions fall on window boundaries, as MuJoCo C's do.
    np.testing.assert_allclose(got.time_to_rest / 0.1, np.round(got.time_to_rest / 0.1), atol=1e-9)
    np.testing.assert_allclose(np.median(got.time_to_rest), np.median(ref.time_to_rest), atol=0.2)


def test_continuous_batching_is_one_big_batch(settled):
    """12 drops through 4 slots (each refilled on the device as its drop finishes) against 12 slots that each
    settle one drop, with every kernel launched from Python instead of a graph: the same results."""
    name = CLASSES[0]
    poses, refilled, _ = settled[name]
    one_batch = settle_engines.make_engine(_config(batch=N_DROPS, graph=False))
    _assert_same(one_batch.settle(name, poses), refilled)
    assert [r.slots for r in one_batch.for_class(name).stage_log] == [N_DROPS]


def test_tail_stages_give_the_same_results_as_one_batch(settled):
    """Busy slots moved to smaller batches once the queue is empty: every drop's result as without tail stages."""
    name = CLASSES[1]
    poses, one_stage, _ = settled[name]
    staged = settle_engines.make_engine(_config(batch=8, tail_shrink=2, min_tail_batch=2))
    engine = staged.for_class(name)
    assert engine.stages == [8, 4, 2]
    _assert_same(staged.settle(name, poses), one_stage)
    # Each stage that ran began with drops still busy, no more than its slots; the first took the batch.
    log = engine.stage_log
    assert len(log) >= 2 and (log[0].slots, log[0].busy_at_start) == (8, 8)
    assert [r.slots for r in log] == engine.stages[: len(log)]
    assert all(0 < r.busy_at_start <= r.slots for r in log[1:])


def test_a_device_split_is_one_engine_in_order(settled):
    """DeviceSplit (one engine per GPU, each from its own thread) here with two engines sharing the CPU device: each
    settles its contiguous half of the drops in queues of 4, and the results, concatenated, are one engine's."""
    from sim import settle_warp

    name = CLASSES[0]
    poses, one_engine, _ = settled[name]
    engines = [settle_warp.SettleEngine(name, SLOTS, tail_shrink=1, device="cpu") for _ in range(2)]
    split = settle_warp.DeviceSplit(engines)
    _assert_same(split.settle(poses, queue=4), one_engine)
    # Each engine: 6 drops, a queue of 4 and one of 2.
    assert [(r.slots, r.busy_at_start) for r in split.stage_log] == [(SLOTS, 4), (SLOTS, 2)] * 2
    with pytest.raises(ValueError, match="replay graphs"):
        settle_warp.DeviceSplit([settle_warp.SettleEngine(name, SLOTS, device="cpu", graph=False)])


def test_timeout_and_leaving_the_table():
    name = CLASSES[0]
    params = SettleParams(horizon=0.3)
    poses = _poses(name, 4, seed=1)
    poses[0, :2] = (2.0, 0.0)  # beyond the table's footprint
    c = _config(batch=2)
    c.params.horizon = 0.3
    warp = settle_engines.make_engine(c).settle(name, poses)
    ref = drops.settle_c(name, poses, params, drops.batched_config())
    for result in (warp, ref):
        assert result.left_table[0] and not result.settled[0]
        assert result.timed_out[1:].all(), "0.3 s is too short for any drop to pass two quiet windows"
    np.testing.assert_allclose(warp.time_to_rest, ref.time_to_rest, atol=1e-9)  # 0.1 s (left), then the horizon


def test_bad_input_is_refused_with_what_is_valid(warp_engine):
    name = CLASSES[0]
    with pytest.raises(ConfigError, match="shape"):
        warp_engine.settle(name, np.zeros((3, 6)))
    bad = _poses(name, 2, seed=2)
    bad[1, 3:] = (1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="drop pose 1"):
        warp_engine.settle(name, bad)
    with pytest.raises(AssetError, match="unknown object class 'drill'; known: 003_cracker_box"):
        warp_engine.settle("drill", bad[:1])
    for field, value in (("batch", 0), ("queue", 0), ("tail_shrink", 0), ("windows_per_launch", 0)):
        with pytest.raises(ConfigError, match=">= 1"):
            settle_engines.make_engine(_config(**{field: value}))
    with pytest.raises(ConfigError, match=r"no Warp device 'cuda:7'.*devices: cpu"):
        settle_engines.make_engine(_config(device="cuda:7"))
    with ThreadPoolExecutor(1) as pool, pytest.raises(ConfigError, match="no executor"):
        settle_engines.make_engine(_config(), executor=pool)


def test_the_settle_bench_writes_the_issue_records():
    """`rb bench settle --engine warp`: one record per engine and class with the issue's fields, its agreement
    that of the same drops settled by both engines (the bench's drops: seed 0) on the first --c-drops drops."""
    from rb.bench import settle
    from sim import settle_warp

    name, n = CLASSES[0], 4
    r = settle.bench_settle(n=n, batch=2, classes=[name], workers=1, engine="warp", c_drops=3)
    (record,) = r["records"]
    assert set(record) == {
        "engine",
        "class",
        "card",
        "drops",
        "devices",
        "slots_per_device",
        "slots",
        "settles_per_s",
        "face_agreement",
    }
    device = settle_warp.warp_devices(0)[0]  # the bench runs on all of Warp's devices, the first named
    assert (record["engine"], record["class"], record["card"]) == ("warp", name, settle_warp.card(device))
    n_devices = len(settle_warp.warp_devices(0))
    assert (record["devices"], record["slots_per_device"], record["slots"]) == (n_devices, 2, 2 * n_devices)
    assert (record["drops"], r["c_drops"]) == (n, 3)
    poses = _poses(name, n, seed=0)[:3]
    c = _config(batch=2, device=str(device))
    faces = [drops.resting_face(settle_engines.make_engine(c).settle(name, poses).poses)]
    faces.append(drops.resting_face(drops.settle_c(name, poses, config=drops.batched_config()).poses))
    assert record["face_agreement"] == round(float(np.mean(faces[0] == faces[1])), 4)
    assert record["settles_per_s"] > 0
    with pytest.raises(ConfigError, match="unknown batched settle engine 'c'; known: mjx, warp"):
        settle.bench_settle(n=n, batch=2, classes=[name], workers=1, engine="c")


def test_datagen_selects_the_warp_engine_with_its_fields():
    """--config.settle_engine=warp: the engine of the registry with the config's warp_batch and warp_queue; a bad
    size names those fields."""
    from rb import datagen

    c = datagen.default_pickable_config()
    c.settle_engine, c.warp_batch, c.warp_queue = "warp", 8, 16
    engine = datagen.settle_engine(c)
    assert isinstance(engine, settle_engines.WarpEngine) and (engine.batch, engine.queue) == (8, 16)
    c.warp_batch = 0
    with pytest.raises(ConfigError, match="settle_engine='warp', warp_batch=0, warp_queue=16"):
        datagen.settle_engine(c)
