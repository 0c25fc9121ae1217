"""The labelled dataset format: round trip, resume after SIGKILL, folder identity, split disjointness, streaming."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from learn import synthetic
from rbcore import dataset
from rbcore.dataset_loader import ShardDataset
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
        dataset.DatasetWriter(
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
        dataset.DatasetWriter(tmp_path / "a", "pickable", {}, "i_shape", ["a"], 8, {"train": [1, 3], "val": [3]})
    synthetic.write_synthetic(tmp_path / "b", "pickable", SEEDS, samples_per_unit=4)
    piles = {s: {int(x) for b in ShardDataset(tmp_path / "b", s, 16) for x in b.pile_seed} for s in SEEDS}
    assert piles == {s: set(v) for s, v in SEEDS.items()}
    w = dataset.DatasetWriter(tmp_path / "c", "pickable", {}, "i_shape", synthetic.CLASSES, 8, SEEDS)
    unit = synthetic.synthetic_unit(np.random.default_rng(0), "pickable", 10, 4)
    with pytest.raises(DatasetError, match="pile seed 10 is not a 'train' seed"):
        w.write_unit("u", "train", unit, {10: np.zeros((128, 128))})


def test_bad_samples_are_refused_with_the_valid_fields(tmp_path):
    w = dataset.DatasetWriter(tmp_path, "pickable", {}, "i_shape", synthetic.CLASSES, 8, SEEDS)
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
    with dataset.DatasetWriter(root, "pickable", {"t": 1}, "i_shape", synthetic.CLASSES, 1000, SEEDS) as w:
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
