"""The settle engines: MJX (continuous batching) against MuJoCo C, timeouts and leaving the table.

Compiling the MJX program takes ~15-25 s on CPU per engine; the engines are built once per module.
"""

import mujoco
import numpy as np
import pytest

from rbcore.errors import ConfigError
from sim import drops
from sim.settle import SettleParams

CLASS = "036_wood_block"  # two hulls: the cheapest class to compile
N_DROPS = 24
FACE_AGREEMENT = 0.9


def _drop_poses(n: int, seed: int) -> np.ndarray:
    return drops.random_drop_poses(CLASS, n, np.random.default_rng(seed))


@pytest.fixture(scope="module")
def mjx_engine():
    """The MJX engine of the registry, 8 slots, its program compiled for N_DROPS drops (once, for the module)."""
    from sim import settle_engines

    c = settle_engines.default_config()
    c.name, c.mjx.batch, c.mjx.queue = "mjx", 8, N_DROPS
    return settle_engines.make_engine(c)


@pytest.fixture(scope="module")
def engine(mjx_engine):
    return mjx_engine.for_class(CLASS)


def test_mjx_engine_through_the_interface(mjx_engine, engine):
    """settle(class, poses) goes through the class's one compiled engine (the batched physics, the config's slots
    and queue), whatever the count: the results of calling that engine directly."""
    from sim import settle_mjx

    assert mjx_engine.name == "mjx" and mjx_engine.batched
    assert isinstance(engine, settle_mjx.SettleEngine) and mjx_engine.for_class(CLASS) is engine
    assert engine.batch == 8 and engine.stages == [8]
    assert engine.config.to_dict() == drops.batched_config().to_dict()
    poses = _drop_poses(5, seed=4)  # fewer drops than the queue: padded into the same program
    got = mjx_engine.settle(CLASS, poses)
    ref = engine.settle(poses, queue=N_DROPS)
    for f in ("poses", "settled", "left_table", "time_to_rest"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f))
    assert got.settled.all() and engine.compile(N_DROPS) == 0.0  # compiled once, for the queue


def test_mjx_agrees_with_mujoco_c(engine):
    poses = _drop_poses(N_DROPS, seed=0)
    ref = drops.settle_c(CLASS, poses, config=drops.batched_config())  # the physics the engine runs
    got = engine.settle(poses)  # 24 drops through 8 slots: every slot is refilled at least twice
    assert ref.settled.all() and got.settled.all()
    assert not got.left_table.any() and not got.timed_out.any()
    agree = np.mean(drops.resting_face(got.poses) == drops.resting_face(ref.poses))
    assert agree >= FACE_AGREEMENT, f"resting face agrees for {agree:.0%} of drops"
    # Results come back in queue order: each final pose is near its own release point.
    assert np.all(np.linalg.norm(got.poses[:, :2] - poses[:, :2], axis=1) < 0.15)
    assert np.all((got.time_to_rest > 0.2) & (got.time_to_rest < 4.0))
    np.testing.assert_allclose(np.median(got.time_to_rest), np.median(ref.time_to_rest), atol=0.2)


def test_timeout_and_leaving_the_table():
    from sim import settle_mjx

    params = SettleParams(horizon=0.3)
    poses = _drop_poses(4, seed=1)
    poses[0, :2] = (2.0, 0.0)  # beyond the table's footprint
    for result in (
        settle_mjx.SettleEngine(CLASS, batch=4, params=params).settle(poses),
        drops.settle_c(CLASS, poses, params, drops.batched_config()),
    ):
        assert result.left_table[0] and not result.settled[0]
        assert result.timed_out[1:].all(), "0.3 s is too short for any drop to pass two quiet windows"
        np.testing.assert_allclose(result.time_to_rest[1:], 0.3, atol=1e-4)


def test_bad_drop_poses_are_rejected():
    with pytest.raises(ConfigError, match="shape"):
        drops.check_poses(np.zeros((3, 6)))
    bad = _drop_poses(2, seed=2)
    bad[1, 3:] = (1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="drop pose 1"):
        drops.settle_c(CLASS, bad)


def test_resting_face_names_the_up_axis():
    from rbcore.geometry import axis_angle_to_quat

    up_z = np.array([[0, 0, 0, 1.0, 0, 0, 0]])
    flipped = np.concatenate([[0, 0, 0], axis_angle_to_quat(np.array([1.0, 0, 0]), np.pi)])[None]
    x_up = np.concatenate([[0, 0, 0], axis_angle_to_quat(np.array([0, 1.0, 0]), -np.pi / 2)])[None]
    assert drops.resting_face(np.concatenate([up_z, flipped, x_up])).tolist() == [4, 5, 0]


def test_drop_physics_options_and_result_slicing():
    """The labels' drops run the world's physics (box table, solver caps); the batched engines' a plane and 4 / 8."""
    from sim import scene

    world = scene.default_config()
    c = drops.default_config()
    for key in ("timestep", "cone", "impratio", "iterations", "ls_iterations", "table_type", "table_half_size"):
        assert c[key] == world[key], key
    w = drops.drop_world(CLASS, c)
    assert (w.model.opt.iterations, w.model.opt.ls_iterations) == (100, 50) and 6 in set(w.model.geom_condim)
    assert w.model.geom_type[0] == mujoco.mjtGeom.mjGEOM_BOX
    b = drops.drop_world(CLASS, drops.batched_config())
    assert (b.model.opt.iterations, b.model.opt.ls_iterations) == (4, 8)
    assert b.model.geom_type[0] == mujoco.mjtGeom.mjGEOM_PLANE
    c.contact_condim = 3
    assert set(drops.drop_world(CLASS, c).model.geom_condim) == {3}
    c.contact_condim = 5
    with pytest.raises(ConfigError, match="contact_condim"):
        drops.drop_world(CLASS, c)
    r = drops.DropResult(np.arange(28.0).reshape(4, 7), np.array([1, 0, 1, 0], bool), np.zeros(4, bool), np.arange(4.0))
    parts = [r[:1], r[1:3], r[3:]]
    assert [len(p) for p in parts] == [1, 2, 1]
    joined = drops.DropResult.concatenate(parts)
    for f in ("poses", "settled", "left_table", "time_to_rest"):
        np.testing.assert_array_equal(getattr(joined, f), getattr(r, f))


def test_large_cpu_batches_are_refused_with_advice():
    import jax

    from sim import settle_mjx

    if jax.default_backend() != "cpu":
        pytest.skip("the guard is for the CPU backend")
    with pytest.raises(ConfigError, match="settle_c"):
        settle_mjx.SettleEngine(CLASS, batch=settle_mjx.CPU_MAX_BATCH + 1)


def test_hull_collision_is_the_pieces_against_a_plane():
    """The drops' one-hull body has the pieces' mass, inertia and contact properties, and under any rotation its
    lowest point (where a plane touches it) is the pieces' lowest point; a bad ``collision`` names the choices."""
    from rbcore.geometry import quat_to_mat, random_quat
    from sim import objects

    name = "035_power_drill"  # 16 pieces
    c = drops.default_config()
    hull = drops.drop_world(name, c)
    c.collision = "pieces"
    pieces = drops.drop_world(name, c)
    mh, mp = hull.model, pieces.model
    assert len(hull.object_geoms[0]) == 1 and len(pieces.object_geoms[0]) == 16
    b = hull.object_bodies[0]
    np.testing.assert_allclose(mh.body_mass[b], mp.body_mass[b])
    np.testing.assert_allclose(mh.body_inertia[b], mp.body_inertia[b])
    gh, gp = hull.object_geoms[0][0], pieces.object_geoms[0][0]
    for field in ("geom_friction", "geom_condim", "geom_contype", "geom_conaffinity", "geom_solref", "geom_solimp"):
        np.testing.assert_array_equal(getattr(mh, field)[gh], getattr(mp, field)[gp])
    mesh = mh.geom_dataid[gh]
    adr, num = mh.mesh_vertadr[mesh], mh.mesh_vertnum[mesh]
    # MuJoCo stores mesh vertices about the mesh's centre of volume; geom_pos/quat place them in the body frame.
    R_geom = quat_to_mat(mh.geom_quat[gh][None])[0]
    union = mh.mesh_vert[adr : adr + num] @ R_geom.T + mh.geom_pos[gh]
    every = objects.load(name).hull_vertices()
    assert num < len(every)
    R = quat_to_mat(random_quat(np.random.default_rng(0), 200))
    np.testing.assert_allclose(
        np.einsum("nij,vj->nvi", R, union)[..., 2].min(1),
        np.einsum("nij,vj->nvi", R, every)[..., 2].min(1),
        atol=1e-5,
    )
    c.collision = "spheres"
    with pytest.raises(ConfigError, match=r"collision.*hull"):
        drops.drop_world(name, c)


def test_hull_merge_refuses_pieces_with_different_contact_properties():
    from sim import objects, scene

    name = "035_power_drill"
    spec = scene.new_world_spec(drops.default_config(), gripper=None)
    scene.add_objects(
        spec, [scene.ObjectSlot(name, np.array([0.5, 0, 0.5, 1.0, 0, 0, 0]))], gripper=None, visuals=False
    )
    pieces = [g for g in spec.body(f"obj0/{name}").geoms if g.contype]
    pieces[3].friction = [0.3, 0.005, 0.003]
    with pytest.raises(ConfigError, match="differ in contact properties"):
        drops._merge_pieces(spec, f"obj0/{name}", objects.load(name).hull_vertices())


def test_tail_stages_give_the_same_results_as_one_batch(engine):
    """Busy slots moved to smaller batches once the queue is empty: every drop's result as without tail stages."""
    from sim import settle_mjx

    staged = settle_mjx.SettleEngine(CLASS, batch=8, tail_shrink=2, min_tail_batch=4)
    assert staged.stages == [8, 4] and engine.stages == [8]
    poses = _drop_poses(N_DROPS, seed=0)  # the queue of test_mjx_agrees_with_mujoco_c: its program is compiled
    a, b = engine.settle(poses), staged.settle(poses)
    # The same drops in a program of another batch size: equal up to float32 rounding carried through a settle
    # (XLA's code for a batch of 4 is not bit-identical to that for 8: 2e-5 seen on one CPU), the same rest.
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-4)
    np.testing.assert_array_equal(drops.resting_face(b.poses), drops.resting_face(a.poses))
    np.testing.assert_array_equal(b.settled, a.settled)
    np.testing.assert_array_equal(b.left_table, a.left_table)
    np.testing.assert_allclose(b.time_to_rest, a.time_to_rest, atol=1e-6)
    # Each tail stage began with drops still busy, no more than its slots.
    assert [r.slots for r in staged.stage_log] == [8, 4]
    assert all(0 < r.busy_at_start <= r.slots for r in staged.stage_log[1:])
    with pytest.raises(ValueError, match="tail_shrink"):
        settle_mjx.SettleEngine(CLASS, batch=8, tail_shrink=0)


def test_rest_agreement_compares_a_release_with_where_it_came_to_rest():
    from rbcore.geometry import axis_angle_to_quat, quat_mul

    released = _drop_poses(1, 7)[0]
    rested = drops.settle_c(CLASS, released[None]).poses[0]
    same = drops.rest_agreement(CLASS, released, rested)
    assert same.same_face and same.position_error < 1e-6 and same.tilt_error < 1e-3
    assert np.allclose(same.predicted, rested)
    # Moved 5 cm and tipped onto another face: both are seen.
    tipped = rested.copy()
    tipped[:2] += [0.03, 0.04]
    tipped[3:] = quat_mul(axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.pi / 2), rested[3:])
    other = drops.rest_agreement(CLASS, released, tipped)
    assert not other.same_face
    assert other.position_error == pytest.approx(0.05, abs=1e-6)
    assert other.tilt_error == pytest.approx(np.pi / 2, abs=1e-3)
    assert other.same_face_from_release is None and other.release_offset == 0.0
    # Released 1 cm off the plan: the offset is measured, and the drop from there is compared too.
    off = released.copy()
    off[0] += 0.01
    seen = drops.rest_agreement(CLASS, released, rested, released=off)
    assert seen.release_offset == pytest.approx(0.01, abs=1e-9) and seen.release_angle < 1e-6
    assert seen.same_face and seen.same_face_from_release
    np.testing.assert_array_equal(seen.released, off)  # the poses compared are kept
    np.testing.assert_array_equal(seen.planned, released)
    np.testing.assert_array_equal(seen.actual, rested)
