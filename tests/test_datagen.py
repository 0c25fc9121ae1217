"""Pickable data generation end to end on a tiny config: labels, splits, resume, loader, kills, locks."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rb import datagen, datagen_units
from rbcore.dataset import read_manifest
from rbcore.dataset_loader import ShardDataset
from rbcore.errors import AssetError, ConfigError, SceneError
from sim import grippers


@pytest.fixture(scope="module")
def tiny_config():
    c = datagen.default_pickable_config()
    c.train_seeds, c.val_seeds, c.test_seeds = (0, 2), (2, 3), (3, 3)
    c.targets_per_pile, c.candidates_per_unit, c.grasps_per_candidate, c.shard_size = 1, 8, 2, 16
    return c


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, tiny_config):
    out = tmp_path_factory.mktemp("pickable")
    summary = datagen.generate(out, "pickable", tiny_config, workers=2, progress=False)
    return out, summary


def test_generates_labelled_samples_per_split(dataset, tiny_config):
    out, summary = dataset
    assert summary["units"] == 3 and summary["samples"] == 3 * 8 * 2
    assert summary["complete"] and summary["generated"] == 3 and summary["kept_from_before"] == 0
    assert 0.0 <= summary["positive_rate"]["pickable"] <= 1.0
    m = read_manifest(out)
    assert m["kind"] == "pickable" and m["counts"]["train"]["samples"] == 32 and m["counts"]["val"]["samples"] == 16
    batches = list(ShardDataset(out, "train", batch_size=8, rng=np.random.default_rng(0)))
    assert sum(len(b.pile_seed) for b in batches) == 32
    b = batches[0]
    assert set(np.unique(np.concatenate([x.pile_seed for x in batches]))) <= {0, 1}
    np.testing.assert_allclose(np.linalg.norm(b.grasp_axis, axis=1), 1.0, atol=1e-5)
    # Candidates lie 2 cm above the table in the reorientation area beside the pile.
    assert np.all((b.candidate_pose[:, 1] > -0.56) & (b.candidate_pose[:, 1] < -0.24))
    assert b.heightmap.shape == (8, 128, 128) and b.heightmap.max() > 0.01


def test_rerun_resumes_without_duplicates(dataset, tiny_config):
    out, _ = dataset
    again = datagen.generate(out, "pickable", tiny_config, workers=1, progress=False)
    assert again["complete"] and again["generated"] == 0 and again["kept_from_before"] == 3
    assert again["units"] == 3 and again["samples"] == 3 * 8 * 2 and "positive_rate" not in again
    assert read_manifest(out)["counts"]["train"]["samples"] == 32


def _rows_by_unit(root):
    from rbcore.dataset import load_npz, shard_paths

    out = {}
    for split in ("train", "val", "test"):
        for path in shard_paths(root, split):
            z = load_npz(path)
            ends = np.cumsum(z["unit_rows"])
            for unit, a, b in zip(z["units"], ends - z["unit_rows"], ends, strict=True):
                out[str(unit)] = {k: v[a:b] for k, v in z.items() if k not in ("units", "unit_rows")}
    return out


def test_a_resumed_run_regenerates_the_units_of_damaged_files(dataset, tiny_config, tmp_path):
    import shutil

    from rbcore import dataset as files

    src, _ = dataset
    out = tmp_path / "d"
    shutil.copytree(src, out)
    shard = files.shard_paths(out, "train")[0]
    shard.write_bytes(shard.read_bytes()[:100])
    scene = files.scene_path(out, 2)  # the val pile: its shard is sound, but regenerating its unit rewrites the scene
    scene.write_bytes(scene.read_bytes()[:100])
    again = datagen.generate(out, "pickable", tiny_config, workers=1, progress=False)
    assert again["complete"] and (again["generated"], again["kept_from_before"]) == (2, 1)
    replaced = again["replaced_damaged"]
    damaged = ["scenes/scene_2.npz", "shards/train/shard_00000.npz", "shards/val/shard_00000.npz"]
    assert [r.split(":")[0] for r in replaced] == damaged
    assert "holds samples of pile 2" in replaced[2]
    want, got = _rows_by_unit(src), _rows_by_unit(out)
    assert sorted(got) == sorted(want)
    for unit, rows in want.items():
        for field, a in rows.items():
            np.testing.assert_array_equal(got[unit][field], a, err_msg=f"{unit} {field}")
    assert scene.read_bytes() == (src / "scenes" / "scene_2.npz").read_bytes()
    assert files.verify(out)["by_checksum"] == len(files.data_files(out)) == 6


def test_units_are_deterministic_and_splits_checked(tiny_config):
    a = list(datagen.units(tiny_config))
    assert a == list(datagen.units(tiny_config)) and [u.split for u in a] == ["train", "train", "val"]
    bad = tiny_config.copy_and_resolve_references()
    bad.val_seeds = (1, 3)
    with pytest.raises(ConfigError, match="overlap"):
        datagen.splits(bad)


def test_reorientable_labels_are_consistent(tmp_path):
    c = datagen.default_reorientable_config()
    c.train_seeds, c.val_seeds, c.test_seeds = (1000, 1001), (1001, 1001), (1001, 1001)
    c.targets_per_pile, c.pairs_per_unit, c.shard_size = 1, 6, 8
    summary = datagen.generate(tmp_path / "r", "reorientable", c, workers=1, progress=False)
    assert summary["samples"] == 6
    b = next(iter(ShardDataset(tmp_path / "r", "train", batch_size=6)))
    # The chain plans only if both ends do; lengths are positive exactly where it plans.
    assert np.all(b.reorientable <= (b.graspable & b.placable))
    assert np.all((b.length > 0) == b.reorientable)


def test_unknown_kind_is_rejected(tmp_path, tiny_config):
    with pytest.raises(ConfigError, match="known: pickable, reorientable"):
        datagen.generate(tmp_path, "placeable", tiny_config)


def test_unknown_gripper_is_rejected_before_any_work(tmp_path, tiny_config):
    c = tiny_config.copy_and_resolve_references()
    c.gripper = "v_shape"
    with pytest.raises(AssetError, match="unknown gripper 'v_shape'; known: i_shape, l_shape"):
        datagen.generate(tmp_path / "g", "pickable", c, workers=1, progress=False)
    assert not (tmp_path / "g").exists()


def test_unknown_robot_collision_is_rejected_before_any_work(tmp_path, tiny_config):
    c = tiny_config.copy_and_resolve_references()
    c.robot_collision = "spheres"
    with pytest.raises(AssetError, match="unknown robot collision model 'spheres'; known: capsules, meshes"):
        datagen.generate(tmp_path / "g", "pickable", c, workers=1, progress=False)
    assert not (tmp_path / "g").exists()


def test_the_labels_scenes_use_the_configs_robot_collision(tiny_config, monkeypatch):
    """The task scene and every planning scene a label is planned in (the approach test, the regrasp checks, the
    reorientable chain) collide the robot with the config's model."""
    from plan import primitives
    from sim import task

    built, planned = [], []
    real_task, real_ctx = task.build_task_scene, primitives.MotionContext.for_scene

    def recording_task(*args, **kwargs):
        ts = real_task(*args, **kwargs)
        built.append(ts.collision.name)
        return ts

    def recording_ctx(scene, *args, **kwargs):
        planned.append(scene.collision.name)
        return real_ctx(scene, *args, **kwargs)

    monkeypatch.setattr(task, "build_task_scene", recording_task)
    monkeypatch.setattr(primitives.MotionContext, "for_scene", staticmethod(recording_ctx))
    unit = next(datagen.units(tiny_config))
    for kind, c in [("pickable", tiny_config), ("reorientable", datagen.default_reorientable_config())]:
        c = c.copy_and_resolve_references()
        c.robot_collision = "meshes"
        if kind == "pickable":
            prep, _, _ = datagen_units.pickable_prepare(unit, c, grippers.gripper(c.gripper))
            assert prep is not None
            unsettled = SimpleNamespace(settled=np.zeros(len(prep.released), bool), poses=prep.released)
            for check in ("approach", "regrasp"):  # labels nothing (no drop settled), builds the check's scene
                c.labels.check = check
                datagen_units.pickable_label(prep, unsettled, c)
        else:
            c.pairs_per_unit = 1
            datagen_units.reorientable_unit(unit, c, grippers.gripper(c.gripper))
    assert built == ["meshes", "meshes"]
    assert planned == ["meshes", "meshes", "meshes"]


def test_missing_pile_seeds_are_listed_before_any_work(tmp_path, tiny_config):
    from sim import pile_dataset

    piles = tmp_path / "piles"
    for split, seed in [("train", 0), ("train", 1), ("train", 5), ("eval", 1000)]:
        (piles / split).mkdir(parents=True, exist_ok=True)
        (piles / split / f"pile_{seed:06d}.json").write_text("{}")  # never read: the check comes first
    c = tiny_config.copy_and_resolve_references()
    c.piles = str(piles)
    c.train_seeds, c.val_seeds, c.test_seeds = (0, 8), (8, 10), (1000, 1003)
    with pytest.raises(SceneError) as e:
        datagen.generate(tmp_path / "out", "pickable", c, workers=1, progress=False)
    said = str(e.value)
    assert f"9 of the 13 piles needed are missing from {piles}: seeds 2-4, 6-9, 1001-1002;" in said
    assert f"`rb generate piles --out {piles} --n 13 --eval-fraction 0.230769`" in said
    assert "or leave --config.piles empty" in said
    assert not (tmp_path / "out").exists()  # no folder, no lock, no worker
    # The suggested run's splits hold every missing seed (and the seeds already there keep their split).
    got = pile_dataset.split_seeds(13, 0.230769)
    assert set(got["train"]) == set(range(10)) and set(got["eval"]) == {1000, 1001, 1002}
    c.piles = str(tmp_path / "nowhere")
    with pytest.raises(SceneError, match=r"13 of the 13 piles needed are missing from .*nowhere \(no such folder\)"):
        datagen.generate(tmp_path / "out", "pickable", c, workers=1, progress=False)


def test_cli_generate_pickable_and_foreign_folder(tmp_path, capsys):
    import json

    from rb import cli

    out = tmp_path / "p"
    tiny = [
        "--config.train_seeds=(0,1)",
        "--config.val_seeds=(1,1)",
        "--config.test_seeds=(1,1)",
        "--config.targets_per_pile=1",
        "--config.candidates_per_unit=4",
        "--config.grasps_per_candidate=1",
    ]
    assert cli.main(["generate", "pickable", "--out", str(out), "--workers", "1", *tiny]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 4 and "pickable" in summary["positive_rate"]
    # A rerun of the finished dataset says so, with its size (it said "units": 0, "samples": 0, "pickable": null).
    assert cli.main(["generate", "pickable", "--out", str(out), "--workers", "1", *tiny]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["complete"] and (again["units"], again["samples"], again["kept_from_before"]) == (1, 4, 1)
    other = [*tiny[:-1], "--config.grasps_per_candidate=2"]
    assert cli.main(["generate", "pickable", "--out", str(out), "--workers", "1", *other]) == 2
    assert "holds another run's data (differs in: config)" in capsys.readouterr().err


def test_mjx_settling_gives_the_c_engines_samples(dataset, tiny_config, tmp_path):
    """settle_engine="mjx": the same units, candidates and grasps; labels as with MuJoCo C settling for most drops."""
    c = tiny_config.copy_and_resolve_references()
    c.settle_engine, c.mjx_units_per_round, c.mjx_batch, c.mjx_queue = "mjx", 2, 8, 16
    summary = datagen.generate(tmp_path, "pickable", c, workers=2, progress=False)
    assert summary["units"] == 3 and summary["samples"] == 3 * 8 * 2
    ref_dir, _ = dataset
    for split in ("train", "val"):
        a = next(iter(ShardDataset(ref_dir, split, batch_size=64)))
        b = next(iter(ShardDataset(tmp_path, split, batch_size=64)))
        np.testing.assert_array_equal(a.pile_seed, b.pile_seed)
        np.testing.assert_array_equal(a.candidate_pose, b.candidate_pose)
        np.testing.assert_array_equal(a.grasp_point, b.grasp_point)
        assert np.mean(a.pickable == b.pickable) >= 0.75
    bad = tiny_config.copy_and_resolve_references()
    bad.settle_engine = "bullet"
    with pytest.raises(ConfigError, match="settle_engine"):
        datagen.generate(tmp_path / "x", "pickable", bad, workers=1, progress=False)
    bad.settle_engine, bad.mjx_batch = "mjx", 4096
    import jax

    if jax.default_backend() != "cpu":
        return
    with pytest.raises(ConfigError, match="mjx_batch"):
        datagen.generate(tmp_path / "y", "pickable", bad, workers=1, progress=False)


def test_the_settle_engine_fields_choose_one_engine(tiny_config):
    """settle_engine names an engine of the registry, with its default physics recorded in the dataset identity."""
    from sim import drops, settle_engines

    c = tiny_config.copy_and_resolve_references()
    ids = {}
    for name in settle_engines.NAMES:
        c.settle_engine = name
        e = datagen.settle_engine_config(c)
        assert e.name == name and (e.mjx.batch, e.mjx.queue) == (c.mjx_batch, c.mjx_queue)
        assert (e.warp.batch, e.warp.queue) == (c.warp_batch, c.warp_queue)
        ids[name] = datagen.identity(c)
        assert set(ids[name]) == (set(c.to_dict()) - set(datagen.ENGINE_ONLY)) | {"drop_physics"}
    assert ids["c"]["drop_physics"] == drops.default_config().to_dict()
    for name in ("mjx", "planar", "warp"):
        assert ids[name]["drop_physics"] == drops.batched_config().to_dict()
    c.settle_engine = "planar"
    assert isinstance(datagen.settle_engine(c), settle_engines.PlanarEngine)


def test_regrasp_checks_label_what_the_regrasp_needs(tiny_config):
    """The three pickable checks on the same settled drops: planning the regrasp (with its RRTs) implies its screen."""
    from sim import drops

    unit = next(u for u in datagen.units(tiny_config) if u.split == "val")
    g = grippers.gripper(tiny_config.gripper)
    prep, _, _ = datagen_units.pickable_prepare(unit, tiny_config, g)
    assert prep is not None and prep.gripper is g
    settled = drops.settle_c(prep.class_name, prep.released)
    out = {}
    for check in ("approach", "regrasp", "regrasp_plan"):
        c = tiny_config.copy_and_resolve_references()
        c.labels.check = check
        again, _, _ = datagen_units.pickable_prepare(unit, c, g)  # the same draws for every check
        out[check] = datagen_units.pickable_label(again, settled, c)
    assert all(np.array_equal(out[k]["candidate_pose"], out["approach"]["candidate_pose"]) for k in out)
    a, b = out["regrasp"], out["regrasp_plan"]
    assert np.array_equal(a["grasp_point"], b["grasp_point"])  # the same grasps drawn: the labels compare
    assert np.all(b["pickable"] <= a["pickable"])
    bad = tiny_config.copy_and_resolve_references()
    bad.labels.check = "teleport"
    with pytest.raises(ConfigError, match="unknown pickable check 'teleport'"):
        datagen_units.pickable_label(prep, settled, bad)


def _few_units():
    """A pickable config of 6 units, one shard each."""
    c = datagen.default_pickable_config()
    c.train_seeds, c.val_seeds, c.test_seeds = (0, 6), (6, 6), (6, 6)
    c.targets_per_pile, c.candidates_per_unit, c.grasps_per_candidate, c.shard_size = 1, 4, 1, 1
    return c


# A real `rb generate pickable` run with 2 workers.
GENERATE = textwrap.dedent(
    """
    import json
    import sys

    from ml_collections import ConfigDict

    from rb import datagen

    datagen.generate(sys.argv[1], "pickable", ConfigDict(json.loads(sys.argv[2])), workers=2, progress=False)
    """
)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_a_busy_folder_is_refused_and_kill_9_leaves_no_process_or_lock_behind(tmp_path):
    from rbcore import folder_lock
    from rbcore.errors import FolderBusyError
    from tests.processes import descendants, wait_for, wait_gone

    out, c = tmp_path / "d", _few_units()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    first = subprocess.Popen(
        [sys.executable, "-c", GENERATE, str(out), c.to_json()], env=env, stderr=subprocess.DEVNULL
    )
    try:
        # The first run has written a unit and its workers hold 5 more.
        wait_for(lambda: any((out / "shards" / "train").glob("shard_*.npz")), 300, "the first unit")
        # A second run on the folder is refused before it opens it (which would delete the first's *.tmp).
        unfinished = out / "shards" / "train" / "shard_99999.npz.tmp"
        unfinished.write_bytes(b"")
        with pytest.raises(FolderBusyError, match=rf"{out} is in use by another .* \(PID {first.pid}, holding"):
            datagen.generate(out, "pickable", c, workers=1, progress=False)
        assert unfinished.exists()
        procs = descendants(first.pid)
        assert len(procs) >= 2 and first.poll() is None
    finally:
        first.kill()
        first.wait()
    assert wait_gone(procs, timeout=5) == []  # the workers and the resource tracker
    with folder_lock.locked(out):  # the kernel dropped the killed run's lock
        pass
