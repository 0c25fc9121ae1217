"""The labelled dataset format: round trip, resume after SIGKILL, folder identity, split disjointness, streaming."""

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from learn import synthetic
from rbcore import dataset
from rbcore.dataset_loader import ShardDataset
from rbcore.dataset_writer import DatasetWriter
from rbcore.errors import DatasetError

SEEDS = {"train": [1, 2, 3, 4, 5], "val": [10, 11], "test": [20]}


def _all_samples(root, split):
    rows = set()
    for p in dataset.shard_paths(root, split):
        with np.load(p) as z:
            for seed, cand in zip(z["pile_seed"], z["candidate_pose"], strict=True):
                rows.add((int(seed), cand.tobytes()))
    return rows


def _expected(kind, seeds, per_unit, targets):
    rows = {}
    for split, ss in seeds.items():
        rows[split] = set()
        for s in ss:
            for t in range(targets):
                u = synthetic.synthetic_unit(np.random.default_rng([s, t]), kind, s, per_unit)
                rows[split] |= {(s, c.tobytes()) for c in u["candidate_pose"]}
    return rows


@pytest.mark.parametrize("kind", dataset.KINDS)
def test_round_trip_of_every_field(tmp_path, kind):
    synthetic.write_synthetic(tmp_path, kind, SEEDS, samples_per_unit=8, targets_per_pile=2, shard_size=20)
    m = dataset.read_manifest(tmp_path)
    assert m["kind"] == kind and m["classes"] == list(synthetic.CLASSES) and m["code_version"]
    assert m["counts"]["train"]["samples"] == 5 * 2 * 8 and m["counts"]["units_done"] == 8 * 2
    assert m["schema"]["init_pose"] == {"dtype": "float32", "shape": [7]}
    batches = list(ShardDataset(tmp_path, "train", batch_size=7))
    assert [len(b.pile_seed) for b in batches] == [7] * 11 + [3]
    b = batches[0]
    assert b.heightmap.shape == (7, 128, 128) and b.heightmap.dtype == np.float32
    assert b.init_pose.shape == (7, 7) and b.grasp_axis.shape == (7, 3) and b.class_id.dtype == np.int32
    # Values survive the trip: regenerate the first unit and compare.
    u = synthetic.synthetic_unit(np.random.default_rng([1, 0]), kind, 1, 8)
    for field in dataset.schema(kind):
        np.testing.assert_array_equal(getattr(b, field), u[field][:7])
    np.testing.assert_array_equal(b.heightmap[0], dataset.load_heightmap(tmp_path, 1))
    labels = {"pickable": ("pickable",), "reorientable": ("graspable", "placable", "reorientable", "length")}[kind]
    assert all(getattr(b, f) is not None for f in labels)
    others = {"pickable", "graspable", "placable", "reorientable", "length"} - set(labels)
    assert all(getattr(b, f) is None for f in others)


def test_resume_after_sigkill_has_no_duplicated_or_lost_samples(tmp_path):
    seeds = {"train": list(range(30)), "val": [100, 101]}
    code = (
        "import sys; from learn import synthetic; "
        f"synthetic.write_synthetic(sys.argv[1], 'pickable', {seeds!r}, "
        "samples_per_unit=5, shard_size=12, sleep_s=0.02)"
    )
    out = tmp_path / "ds"
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)])
    deadline = time.time() + 60
    while time.time() < deadline and len(dataset.shard_paths(out, "train")) < 3:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = _all_samples(out, "train")
    assert 0 < len(partial) < 30 * 2 * 5, "the kill should land mid-run"
    subprocess.run([sys.executable, "-c", code, str(out)], check=True)
    want = _expected("pickable", seeds, 5, 2)
    for split in seeds:
        got = _all_samples(out, split)
        n = sum(np.load(p)["pile_seed"].shape[0] for p in dataset.shard_paths(out, split))
        assert n == len(got), "duplicated samples"
        assert got == want[split]
    assert not list(out.rglob("*.tmp"))
    assert dataset.read_manifest(out)["counts"]["train"]["samples"] == 30 * 2 * 5


def test_a_folder_of_another_run_is_refused(tmp_path):
    synthetic.write_synthetic(tmp_path, "pickable", SEEDS, samples_per_unit=4)
    with pytest.raises(DatasetError, match=r"another run's data .*kind"):
        synthetic.write_synthetic(tmp_path, "reorientable", SEEDS, samples_per_unit=4)
    with pytest.raises(DatasetError, match="differs in: config"):
        synthetic.write_synthetic(tmp_path, "pickable", SEEDS, samples_per_unit=5)
    with pytest.raises(DatasetError, match="differs in: gripper"):
        DatasetWriter(
            tmp_path,
            "pickable",
            {"generator": "learn.synthetic", "samples_per_unit": 4, "targets_per_pile": 2},
            "l_shape",
            synthetic.CLASSES,
            64,
            SEEDS,
        )
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    with pytest.raises(DatasetError, match="not empty and has no manifest"):
        synthetic.write_synthetic(other, "pickable", SEEDS)
    with pytest.raises(DatasetError, match="unknown dataset kind 'grasp'; known: pickable, reorientable"):
        dataset.schema("grasp")


def test_splits_are_disjoint_by_pile(tmp_path):
    with pytest.raises(DatasetError, match="pile seed 3 is in both splits"):
        DatasetWriter(tmp_path / "a", "pickable", {}, "i_shape", ["a"], 8, {"train": [1, 3], "val": [3]})
    synthetic.write_synthetic(tmp_path / "b", "pickable", SEEDS, samples_per_unit=4)
    piles = {s: {int(x) for b in ShardDataset(tmp_path / "b", s, 16) for x in b.pile_seed} for s in SEEDS}
    assert piles == {s: set(v) for s, v in SEEDS.items()}
    w = DatasetWriter(tmp_path / "c", "pickable", {}, "i_shape", synthetic.CLASSES, 8, SEEDS)
    unit = synthetic.synthetic_unit(np.random.default_rng(0), "pickable", 10, 4)
    with pytest.raises(DatasetError, match="pile seed 10 is not a 'train' seed"):
        w.write_unit("u", "train", unit, {10: np.zeros((128, 128))})


def test_bad_samples_are_refused_with_the_valid_fields(tmp_path):
    w = DatasetWriter(tmp_path, "pickable", {}, "i_shape", synthetic.CLASSES, 8, SEEDS)
    unit = synthetic.synthetic_unit(np.random.default_rng(0), "pickable", 1, 4)
    with pytest.raises(DatasetError, match="no heightmap"):
        w.write_unit("u0", "train", unit)
    bad = {**unit, "init_pose": unit["init_pose"][:, :3]}
    with pytest.raises(DatasetError, match=r"init_pose.*\(4, 7\)"):
        w.write_unit("u0", "train", bad, {1: np.zeros((128, 128))})
    with pytest.raises(DatasetError, match="missing \\['pickable'\\]"):
        w.write_unit("u0", "train", {k: v for k, v in unit.items() if k != "pickable"}, {1: np.zeros((128, 128))})
    w.write_unit("u0", "train", unit, {1: np.zeros((128, 128))})
    with pytest.raises(DatasetError, match="already written"):
        w.write_unit("u0", "train", unit)


def test_streaming_order_is_seeded_and_shuffles_across_shards(tmp_path):
    synthetic.write_synthetic(tmp_path, "pickable", SEEDS, samples_per_unit=8, shard_size=16)
    ds = ShardDataset(tmp_path, "train", 10, rng=np.random.default_rng(5), buffer_shards=2)
    first = np.concatenate([b.candidate_pose for b in ds])
    again = np.concatenate(
        [b.candidate_pose for b in ShardDataset(tmp_path, "train", 10, rng=np.random.default_rng(5), buffer_shards=2)]
    )
    other = np.concatenate(
        [b.candidate_pose for b in ShardDataset(tmp_path, "train", 10, rng=np.random.default_rng(6), buffer_shards=2)]
    )
    plain = np.concatenate([b.candidate_pose for b in ShardDataset(tmp_path, "train", 10)])
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other) and not np.array_equal(first, plain)
    # Same multiset of samples in every order; a second epoch of one loader differs from its first.
    key = lambda a: sorted(map(bytes, a))  # noqa: E731
    assert key(first) == key(plain) == key(other)
    assert not np.array_equal(first, np.concatenate([b.candidate_pose for b in ds]))
    dropped = list(ShardDataset(tmp_path, "train", 32, rng=np.random.default_rng(0), drop_remainder=True))
    assert [len(b.pile_seed) for b in dropped] == [32, 32] and ds.num_samples == 80


def test_stats_count_samples_and_positives_per_split(tmp_path, capsys):
    import json

    from rb import cli

    root = synthetic.write_synthetic(tmp_path / "d", "reorientable", {"train": [0, 1], "val": [2]}, samples_per_unit=16)
    s = dataset.stats(root)
    assert s["kind"] == "reorientable" and s["scenes"] == 3 and s["bytes_on_disk"] > 0
    train = ShardDataset(root, "train", 8)
    assert s["train"]["samples"] == train.num_samples == 64 and s["val"]["samples"] == 32 and s["test"]["samples"] == 0
    labels = np.concatenate([b.reorientable for b in train])
    assert s["train"]["positive_rate"]["reorientable"] == pytest.approx(labels.mean(), abs=1e-4)
    assert set(s["train"]["reorientable_rate_per_class"]) <= set(synthetic.CLASSES)
    assert cli.main(["dataset", str(root)]) == 0
    assert json.loads(capsys.readouterr().out)["val"]["samples"] == 32


def _write_units(root, sizes, flip=()):
    """pile 1's units u0, u1, ... with sizes[i] synthetic rows each; labels of units in ``flip`` inverted."""
    hm = np.zeros((128, 128), np.float32)
    with DatasetWriter(root, "pickable", {"t": 1}, "i_shape", synthetic.CLASSES, 1000, SEEDS) as w:
        for i, n in enumerate(sizes):
            u = synthetic.synthetic_unit(np.random.default_rng([1, i]), "pickable", 1, n)
            if i in flip:
                u["pickable"] = ~u["pickable"]
            w.write_unit(f"u{i}", "train", u, {1: hm})


def test_shards_record_each_units_rows_and_two_datasets_compare_by_unit(tmp_path):
    import importlib.util
    from pathlib import Path

    sizes = [3, 0, 5, 4]
    _write_units(tmp_path / "a", sizes)
    with np.load(dataset.shard_paths(tmp_path / "a", "train")[0]) as z:
        assert z["units"].tolist() == ["u0", "u1", "u2", "u3"] and z["unit_rows"].tolist() == sizes
    _write_units(tmp_path / "b", sizes, flip={2})
    path = Path(__file__).parents[1] / "benchmarks" / "compare_datasets.py"
    spec = importlib.util.spec_from_file_location("compare_datasets", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.compare(str(tmp_path / "a"), str(tmp_path / "b"))
    assert r["matched_units"] == 4 and r["samples"] == 12 and r["same_input_fraction"] == 1.0
    assert r["labels"]["pickable"]["same_label"] == round(7 / 12, 4)


def _cut(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _overwrite(path):
    path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))  # same size: only a checksum tells


DAMAGE = {
    "truncated shard": (lambda root: dataset.shard_paths(root, "train")[0], _cut),
    "empty shard": (lambda root: dataset.shard_paths(root, "val")[0], lambda p: p.write_bytes(b"")),
    "garbage shard": (lambda root: dataset.shard_paths(root, "train")[-1], _overwrite),
    "truncated scene": (lambda root: dataset.scene_path(root, 2), _cut),
}


@pytest.mark.parametrize("case", DAMAGE)
def test_every_reader_names_a_damaged_file_and_how_to_regenerate_it(tmp_path, capsys, case):
    from rb import cli

    root = synthetic.write_synthetic(tmp_path / "d", "pickable", SEEDS, samples_per_unit=8, shard_size=20)
    where, damage = DAMAGE[case]
    path = where(root)
    damage(path)
    named = rf"{path} is damaged \(.+\); rerun the `rb generate pickable\|reorientable` command that wrote"
    for args in (["dataset", str(root)], ["dataset", str(root), "--verify"]):
        assert cli.main(args) == 2
        err = capsys.readouterr().err
        assert re.search(named, err) or re.search(rf"need regenerating: .*{path} \(", err), err
    with pytest.raises(DatasetError, match=named):
        ShardDataset(root, "val" if "empty" in case else "train", 8).check()
    with pytest.raises(DatasetError, match=named):
        list(ShardDataset(root, "val" if "empty" in case else "train", 8))


def test_the_manifest_records_a_checksum_per_file_and_verify_checks_them(tmp_path, capsys):
    import hashlib
    import json

    from rb import cli
    from rbcore import folder_lock

    root = synthetic.write_synthetic(tmp_path / "d", "pickable", SEEDS, samples_per_unit=8, shard_size=20)
    with folder_lock.locked(root):  # the writers' lock file is not a data file
        pass
    files = dataset.read_manifest(root)["files"]
    data = dataset.data_files(root)
    assert len(data) == len(SEEDS["train"] + SEEDS["val"] + SEEDS["test"]) + sum(
        len(dataset.shard_paths(root, s)) for s in SEEDS
    )
    assert sorted(files) == sorted(p.relative_to(root).as_posix() for p in data)
    for p in data:
        rel = p.relative_to(root).as_posix()
        assert files[rel] == {"sha256": hashlib.sha256(p.read_bytes()).hexdigest(), "bytes": p.stat().st_size}
    assert cli.main(["dataset", str(root), "--verify"]) == 0
    verified = json.loads(capsys.readouterr().out)["verified"]
    assert verified == {"files": len(data), "by_checksum": len(data), "by_reading": 0}
    # One changed byte keeps the size, which is all that readers check: the checksum finds it.
    shard = dataset.shard_paths(root, "test")[0]
    b = bytearray(shard.read_bytes())
    b[len(b) // 2] ^= 1
    shard.write_bytes(bytes(b))
    with pytest.raises(DatasetError, match=rf"{shard} is damaged \(its sha256 differs"):
        dataset.verify(root)


def test_a_folder_written_before_checksums_still_loads_and_verifies_by_reading(tmp_path, capsys):
    import json

    from rb import cli

    root = synthetic.write_synthetic(tmp_path / "d", "reorientable", SEEDS, samples_per_unit=8, shard_size=20)
    manifest = dataset.read_manifest(root)
    manifest.pop("files", None)
    (root / dataset.MANIFEST).write_text(json.dumps(manifest))
    ShardDataset(root, "train", 8).check()
    assert sum(len(b.pile_seed) for b in ShardDataset(root, "train", 8)) == 5 * 2 * 8
    assert cli.main(["dataset", str(root), "--verify"]) == 0
    verified = json.loads(capsys.readouterr().out)["verified"]
    assert verified["by_checksum"] == 0 and verified["by_reading"] == verified["files"] > 0
    assert "records no checksums" in verified["note"] and "read in full instead" in verified["note"]
    _cut(dataset.scene_path(root, 4))
    named = rf"{dataset.scene_path(root, 4)} is damaged \(truncated or corrupt"
    with pytest.raises(DatasetError, match=named):
        ShardDataset(root, "train", 8).check()
    with pytest.raises(DatasetError, match=r"need regenerating: .*scene_4.npz \(truncated or corrupt.*pile 4"):
        dataset.verify(root)


@pytest.mark.parametrize("checksums", [True, False])
def test_a_resumed_writer_replaces_damaged_files_and_regenerates_their_units(tmp_path, checksums):
    import json

    root = synthetic.write_synthetic(tmp_path / "d", "pickable", SEEDS, samples_per_unit=8, shard_size=20)
    scene = dataset.load_heightmap(root, 3)
    if not checksums:  # a folder of an older writer: damage is found by reading every file
        manifest = dataset.read_manifest(root)
        manifest.pop("files", None)
        (root / dataset.MANIFEST).write_text(json.dumps(manifest))
    _cut(dataset.shard_paths(root, "train")[0])
    dataset.shard_paths(root, "val")[0].write_bytes(b"")
    _cut(dataset.scene_path(root, 3))
    writer = DatasetWriter(
        root,
        "pickable",
        {"generator": "learn.synthetic", "samples_per_unit": 8, "targets_per_pile": 2},
        synthetic.DEFAULT_GRIPPER,
        synthetic.CLASSES,
        20,
        SEEDS,
    )
    replaced = {p.path.relative_to(root).as_posix(): p.reason for p in writer.replaced}
    # Train shard 1 is sound but holds pile 3's samples: regenerating them is what writes the scene again.
    assert set(replaced) == {
        "scenes/scene_3.npz",
        "shards/train/shard_00000.npz",
        "shards/train/shard_00001.npz",
        "shards/val/shard_00000.npz",
    }
    assert "holds samples of pile 3" in replaced["shards/train/shard_00001.npz"]
    assert not any(writer.is_done(u) for u in ("pile1_target0", "pile3_target1", "pile10_target0"))
    assert writer.is_done("pile4_target0") and writer.is_done("pile11_target1") and writer.is_done("pile20_target0")
    writer.close()
    synthetic.write_synthetic(root, "pickable", SEEDS, samples_per_unit=8, shard_size=20)
    want = _expected("pickable", SEEDS, 8, 2)
    for split in SEEDS:
        n = sum(len(dataset.load_npz(p, ["pile_seed"])["pile_seed"]) for p in dataset.shard_paths(root, split))
        assert _all_samples(root, split) == want[split] and n == len(want[split])
    np.testing.assert_array_equal(dataset.load_heightmap(root, 3), scene)
    assert dataset.verify(root)["by_checksum"] == len(dataset.data_files(root))
