"""learn/: a tiny training run learns a separable problem; checkpoints, resume, export, the scorer and its errors.

Tiny sizes on CPU: 4-channel ConvNet on the format's 128 x 128 heightmaps, a few hundred synthetic samples.
"""

import functools
import hashlib
import importlib.util
import json
import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from learn import export, metrics, synthetic, train
from learn.models import ModelSpec, ScorerNet
from learn.scorer import Scorer, Scores
from rb import cli
from rbcore import dataset
from rbcore.dataset_loader import ShardDataset
from rbcore.errors import AssetError, ConfigError, ModelError
from rbcore.paths import REPO_ROOT
from sim.grippers import GRIPPERS

TINY_MODEL = {"channels": (4, 4, 4, 4, 4, 4), "mlp_features": (32, 32)}


def tiny_config(kind, data_dir, **kw):
    c = train.default_config()
    c.kind, c.data_dir, c.batch_size, c.eval_batch_size, c.learning_rate = kind, str(data_dir), 32, 256, 1e-2
    for k, v in TINY_MODEL.items():
        c.model[k] = v
    for k, v in kw.items():
        c[k] = v
    return c


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A pickable run of 2 epochs on 768 samples and its validation split."""
    root = tmp_path_factory.mktemp("learn")
    data = synthetic.write_synthetic(
        root / "data", "pickable", {"train": list(range(12)), "val": list(range(100, 104))}, samples_per_unit=32
    )
    work = root / "work"
    result = train.train_and_evaluate(tiny_config("pickable", data, num_epochs=2), work, log=lambda _: None)
    return data, work, result


def test_a_tiny_run_learns_the_separable_problem(trained):
    _, work, result = trained
    assert (result.start_step, result.step) == (0, 48) and len(result.history) == 2
    last = result.history[-1]
    assert last.heads["pickable"].auroc > 0.9 and last.heads["pickable"].accuracy > 0.8
    assert last.val_loss < result.history[0].val_loss
    rows = [json.loads(x) for x in (work / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [24, 48] and rows[-1]["val/pickable/auroc"] == last.heads["pickable"].auroc
    best = json.loads((work / "best.json").read_text())
    assert best["metric"] == "val/pickable/auroc" and best["step"] == result.best_step
    assert (work / "curves.png").read_bytes()[:4] == b"\x89PNG"
    info = json.loads((work / "checkpoints" / "48" / "config" / "metadata").read_text())
    assert info["model"]["channels"] == [4] * 6 and info["classes"] == list(synthetic.CLASSES)


def test_training_shows_progress_within_the_epoch_and_its_rate_counts_only_the_steps(tmp_path, monkeypatch, capsys):
    # On tiny data the rate read 2 samples/s: it was timed from the epoch's start to after its evaluation,
    # checkpoint and plot, the first step's compilation included. Here a clock that only the steps and the
    # checkpoints move: the first step takes 100 s (a compilation), the others 10 ms each, a checkpoint 50 s.
    from types import SimpleNamespace

    now = [0.0]
    real_steps, real_save = train.make_steps, train._Checkpoints.save

    def timed_steps(*args):
        tx, train_step, eval_step = real_steps(*args)

        def step(*a):
            now[0] += 100.0 if now[0] == 0.0 else 0.01
            return train_step(*a)

        return tx, step, eval_step

    def slow_save(self, *a):
        now[0] += 50.0
        return real_save(self, *a)

    monkeypatch.setattr(train, "make_steps", timed_steps)
    monkeypatch.setattr(train._Checkpoints, "save", slow_save)
    monkeypatch.setattr(train, "time", SimpleNamespace(perf_counter=lambda: now[0]))
    # tqdm throttles its redraws on the real clock: where the steps run faster than its 0.1 s (compiled already by
    # another test of the process), the bar would skip 1/8. Every update is drawn here.
    monkeypatch.setattr(train, "tqdm", functools.partial(train.tqdm, mininterval=0, miniters=1))
    data = synthetic.write_synthetic(tmp_path / "data", "pickable", {"train": [0, 1, 2, 3], "val": [100]})
    logs: list[str] = []
    train.train_and_evaluate(tiny_config("pickable", data, num_epochs=1), tmp_path / "work", log=logs.append)
    assert re.search(r"epoch 1: .*\| 1/8 ", capsys.readouterr().err)  # a bar over the epoch's steps, on stderr
    assert logs[-1].endswith(f"({7 * 32 / 0.07:.0f} samples/s)")  # the 7 steps after the first, 10 ms each


def test_checkpoint_round_trip_export_and_identical_scores(trained, tmp_path):
    data, work, _ = trained
    c = tiny_config("pickable", data, num_epochs=2)
    spec = train.model_spec(c, len(synthetic.CLASSES))
    tx, _, _ = train.make_steps(spec, c.learning_rate, c.length_loss_weight)
    params = train.init_params(spec, jax.random.key(1))
    template = train.TrainState(step=jnp.array(0, jnp.int32), params=params, opt_state=tx.init(params))
    restored = train._Checkpoints(work, 2).restore_latest(template)
    assert int(restored.step) == 48
    assert cli.main(["export", str(work / "checkpoints" / "48"), "--out", str(tmp_path)]) == 0
    scorer = Scorer.load(tmp_path, kind="pickable")
    assert scorer.classes == synthetic.CLASSES and scorer.meta["step"] == 48
    # Written by the export (the synthetic data names no robot: the model of the labels before the field).
    assert scorer.meta["robot_collision"] == scorer.robot_collision == "capsules"
    batch = next(iter(ShardDataset(data, "val", 300)))
    i = (batch.pile_seed == batch.pile_seed[0]) & np.all(batch.init_pose == batch.init_pose[0], axis=1)
    ref = ScorerNet(spec).apply({"params": restored.params}, *train.batch_inputs(batch))
    ref_p = np.asarray(jax.nn.sigmoid(ref.logits[:, 0]))[i]
    s = scorer.score(
        batch.heightmap[0],
        int(batch.class_id[0]),
        batch.init_pose[0],
        batch.candidate_pose[i],
        batch.grasp_point[i],
        batch.grasp_axis[i],
    )
    assert isinstance(s, Scores) and s.length is None and s.graspable is None
    np.testing.assert_allclose(s.pickable, ref_p, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(s.validity, s.pickable)
    by_name = scorer.score(
        batch.heightmap[0],
        synthetic.CLASSES[int(batch.class_id[0])],
        batch.init_pose[0],
        batch.candidate_pose[i],
        batch.grasp_point[i],
        batch.grasp_axis[i],
    )
    np.testing.assert_array_equal(by_name.pickable, s.pickable)


def test_resume_after_interruption_continues_from_the_saved_step(tmp_path):
    data = synthetic.write_synthetic(
        tmp_path / "data", "reorientable", {"train": [1, 2, 3, 4], "val": [9]}, samples_per_unit=16
    )
    full = train.train_and_evaluate(
        tiny_config("reorientable", data, batch_size=16, num_epochs=2), tmp_path / "a", log=lambda _: None
    )
    cut = train.train_and_evaluate(
        tiny_config("reorientable", data, batch_size=16, num_epochs=2, num_train_steps=5),
        tmp_path / "b",
        log=lambda _: None,
    )
    assert (cut.step, cut.history) == (5, [])
    logs: list[str] = []
    resumed = train.train_and_evaluate(
        tiny_config("reorientable", data, batch_size=16, num_epochs=2), tmp_path / "b", log=logs.append
    )
    assert (resumed.start_step, resumed.step) == (5, 16) and "resumed from" in logs[0]
    assert [m.step for m in resumed.history] == [8, 16]
    a, b = full.history[-1], resumed.history[-1]
    assert set(a.heads) == {"graspable", "placable", "reorientable"} and a.length_l1 is not None
    np.testing.assert_allclose(b.val_loss, a.val_loss, rtol=1e-5)
    for h in a.heads:
        assert a.heads[h].auroc == pytest.approx(b.heads[h].auroc, abs=1e-6)
    export.export(tmp_path / "b", tmp_path / "scorer")
    s = Scorer.load(tmp_path / "scorer", kind="reorientable")
    out = s.score(
        np.zeros((128, 128)),
        0,
        np.array([0.5, 0, 0.05, 1, 0, 0, 0]),
        np.tile([0.5, 0, 0.3, 1, 0, 0, 0], (3, 1)),
        np.zeros(3),
        np.array([0, 0, 1.0]),
    )
    assert out.length.shape == (3,) and (out.length >= 0).all() and out.pickable is None
    np.testing.assert_allclose(out.validity, out.graspable * out.placable * out.reorientable, rtol=1e-6)


def test_rb_train_parses_config_overrides(trained, tmp_path, capsys):
    data, _, _ = trained
    args = [
        "train",
        "--config",
        "configs/pickable.py",
        "--workdir",
        str(tmp_path),
        f"--config.data_dir={data}",
        "--config.batch_size=16",
        "--config.num_train_steps=2",
        "--config.model.channels=(4,4,4,4,4,4)",
        "--config.model.mlp_features",
        "(32,32)",
        "--config.learning_rate=0.01",
    ]
    assert cli.main(args) == 0
    assert json.loads(capsys.readouterr().out)["step"] == 2
    assert cli.main(args) == 0  # resumes: the log line goes to stderr, stdout stays JSON
    out = capsys.readouterr()
    assert json.loads(out.out)["start_step"] == 2 and "resumed from" in out.err
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["batch_size"] == 16 and saved["model"]["channels"] == [4] * 6 and saved["learning_rate"] == 0.01
    assert cli.main(["train", "--workdir", str(tmp_path), "--config.batch_sise=8"]) == 2
    assert "unknown config field 'batch_sise'" in capsys.readouterr().err
    # Another model in the same workdir is refused, naming only the field that differs.
    assert cli.main([*args[:-3], "--config.model.mlp_features=(16,16)"]) == 2
    assert "holds a run of another model (model.mlp_features: [32, 32] -> [16, 16]);" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="is a 'pickable' dataset"):
        train.train_and_evaluate(tiny_config("reorientable", data), tmp_path / "x")


def _exported(trained, tmp_path):
    _, work, _ = trained
    export.export(work, tmp_path)
    return tmp_path


def test_bad_scorer_files_give_clear_errors(trained, tmp_path, monkeypatch):
    d = _exported(trained, tmp_path / "s")
    with pytest.raises(ModelError, match="not an exported scorer"):
        Scorer.load(tmp_path / "nothing")
    with pytest.raises(ModelError, match="holds a 'pickable' scorer, not 'reorientable'"):
        Scorer.load(d, kind="reorientable")
    with pytest.raises(ModelError, match="trained for the 'i_shape' gripper, not 'l_shape'"):
        Scorer.load(d, gripper="l_shape")
    with pytest.raises(ModelError, match="trained for the 'i_shape' gripper, not 'l_shape'"):
        Scorer.load(d, gripper=GRIPPERS["l_shape"])
    with pytest.raises(AssetError, match="unknown gripper 'v_shape'; known: i_shape, l_shape"):
        Scorer.load(tmp_path / "nothing", gripper="v_shape")  # the name is resolved before any file is read
    assert Scorer.load(d, gripper=GRIPPERS["i_shape"]).gripper == "i_shape"
    weights = (d / "weights.msgpack").read_bytes()
    (d / "weights.msgpack").write_bytes(weights[:-10])
    with pytest.raises(ModelError, match="corrupt"):
        Scorer.load(d)
    # Weights of another architecture, with a matching checksum: the shapes are checked.
    other = ModelSpec(kind="pickable", num_classes=3, channels=(4,) * 6, mlp_features=(16, 16))
    blob = serialization.msgpack_serialize(jax.tree.map(np.asarray, train.init_params(other, jax.random.key(0))))
    (d / "weights.msgpack").write_bytes(blob)
    meta = json.loads((d / "scorer.json").read_text())
    (d / "scorer.json").write_text(json.dumps({**meta, "weights_sha256": hashlib.sha256(blob).hexdigest()}))
    with pytest.raises(
        ModelError, match=r"do not fit the architecture: .*cand_proj/kernel: \(27, 16\) \(expected \(27, 32\)\)"
    ):
        Scorer.load(d)
    (d / "scorer.json").write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        Scorer.load(d)
    (d / "scorer.json").write_text(json.dumps({**meta, "model": {**meta["model"], "depth": 3}}))
    with pytest.raises(ModelError, match="unknown model spec fields \\['depth'\\]"):
        Scorer.load(d)
    monkeypatch.setenv("RB_ASSETS", str(tmp_path / "assets"))
    with pytest.raises(ModelError, match="default pickable scorer weights for the i_shape gripper are not shipped yet"):
        Scorer.load(kind="pickable")
    with pytest.raises(ModelError, match="no checkpoint in"):
        export.export(tmp_path / "assets", tmp_path / "out")


def test_scorer_checks_inputs(trained, tmp_path):
    s = Scorer.load(_exported(trained, tmp_path))
    pose = np.array([0.5, 0, 0.1, 1, 0, 0, 0])
    with pytest.raises(ModelError, match="unknown class 'drill'; known: box_a, box_b, bottle"):
        s.score(np.zeros((128, 128)), "drill", pose, pose[None], np.zeros(3), np.array([0, 0, 1.0]))
    with pytest.raises(ModelError, match="heightmap must be"):
        s.encode_scene(np.zeros((64, 64)))
    # One ConvNet pass serves any number of candidates; chunked scoring matches a single pass.
    emb = s.encode_scene(np.zeros((128, 128)))
    many = np.tile(pose, (9000, 1))
    many[:, 2] = np.linspace(0.05, 0.35, 9000)
    full = s.score(emb, 0, pose, many, np.zeros(3), np.array([0, 0, 1.0])).pickable
    part = s.score(emb, 0, pose, many[-100:], np.zeros(3), np.array([0, 0, 1.0])).pickable
    np.testing.assert_allclose(full[-100:], part, rtol=1e-5, atol=1e-6)
    assert full[-1] > full[0]  # high candidates are pickable in the synthetic problem


def _with_nan_weight(folder, name=("cand_proj", "kernel")):
    """Writes a NaN into one parameter of an exported folder, with a matching checksum (a diverged run's export)."""
    params = serialization.msgpack_restore((folder / "weights.msgpack").read_bytes())
    leaf = params
    for k in name[:-1]:
        leaf = leaf[k]
    leaf[name[-1]] = np.array(leaf[name[-1]], copy=True)
    leaf[name[-1]].flat[3] = np.nan
    blob = serialization.msgpack_serialize(params)
    (folder / "weights.msgpack").write_bytes(blob)
    meta = json.loads((folder / "scorer.json").read_text())
    (folder / "scorer.json").write_text(json.dumps({**meta, "weights_sha256": hashlib.sha256(blob).hexdigest()}))
    return params


def test_non_finite_weights_are_refused_naming_the_file_and_parameter(trained, tmp_path):
    d = _exported(trained, tmp_path / "s")
    params = _with_nan_weight(d)
    with pytest.raises(
        ModelError, match=r"weights\.msgpack: parameter cand_proj/kernel: 1 of \d+ values are NaN or Inf"
    ):
        Scorer.load(d)
    s = Scorer.load(_exported(trained, tmp_path / "ok"))
    with pytest.raises(ModelError, match=r"Scorer: parameter cand_proj/kernel: 1 of \d+ values are NaN or Inf"):
        Scorer(s.spec, params, s.classes, s.gripper, s.meta)
    # `rb bench scorer` refuses the folder instead of timing a scorer whose every score is NaN.
    assert cli.main(["bench", "scorer", "--scorers", str(d), "--json", str(tmp_path / "b.json")]) == 2


def test_export_refuses_a_checkpoint_with_non_finite_weights(trained, tmp_path):
    import shutil

    import orbax.checkpoint as ocp

    _, work, _ = trained
    step = tmp_path / "checkpoints" / "48"
    shutil.copytree(work / "checkpoints" / "48" / "config", step / "config")
    state = ocp.StandardCheckpointer().restore((work / "checkpoints" / "48" / "state").absolute())
    state["params"]["out"]["bias"] = np.full_like(state["params"]["out"]["bias"], np.inf)
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save((step / "state").absolute(), state)
    with pytest.raises(ModelError, match=r"checkpoints/48: parameter out/bias: 1 of 1 values are NaN or Inf"):
        export.export(step, tmp_path / "out")
    assert not (tmp_path / "out" / "weights.msgpack").exists()


def test_non_finite_scoring_inputs_are_refused(trained, tmp_path):
    s = Scorer.load(_exported(trained, tmp_path))
    pose = np.array([0.5, 0, 0.1, 1, 0, 0, 0])
    cands = np.tile(pose, (4, 1))
    args = (0, pose, cands, np.zeros(3), np.array([0, 0, 1.0]))
    empty = s.score(np.zeros((128, 128)), *args).validity
    for fill in (np.nan, np.inf, -np.inf):
        with pytest.raises(ModelError, match="heightmap: 16384 of 16384 values are NaN or Inf"):
            s.score(np.full((128, 128), fill), *args)
    hole = np.zeros((128, 128))
    hole[5, 7] = np.nan
    with pytest.raises(ModelError, match=r"heightmap: 1 of 16384 values are NaN or Inf \(first at index \(5, 7\)\)"):
        s.encode_scene(hole)
    emb = np.array(s.encode_scene(np.zeros((128, 128))))
    np.testing.assert_array_equal(s.score(emb, *args).validity, empty)
    emb[0] = np.nan
    with pytest.raises(ModelError, match=r"scene embedding: 1 of [0-9]+ values are NaN or Inf"):
        s.score(emb, *args)
    bad_cands = cands.copy()
    bad_cands[2, 4] = np.inf
    bad_init = pose.copy()
    bad_init[0] = np.nan
    for i, (name, value) in enumerate(
        [
            ("init_pose", bad_init),
            ("candidate_poses", bad_cands),
            ("grasp_points", [0, np.nan, 0]),
            ("grasp_axes", [np.nan] * 3),
        ]
    ):
        bad = list(args)
        bad[i + 1] = np.asarray(value, float)
        with pytest.raises(ModelError, match=rf"{name}: [0-9]+ of [0-9]+ values are NaN or Inf"):
            s.score(np.zeros((128, 128)), *bad)


def test_auroc_matches_pairwise_counting():
    rng = np.random.default_rng(0)
    y = rng.random(200) < 0.3
    s = np.round(rng.random(200) + 0.5 * y, 1)  # ties on purpose
    pos, neg = s[y], s[~y]
    pairs = (pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean()
    assert metrics.auroc(y, s) == pytest.approx(pairs)
    assert np.isnan(metrics.auroc(np.ones(3, bool), np.arange(3.0)))
    m = metrics.binary_metrics(np.array([1, 1, 0, 0], bool), np.array([0.9, 0.4, 0.6, 0.1]))
    assert (m.accuracy, m.f1, m.auroc) == (0.5, 0.5, 0.75)


def test_rb_bench_scorer_times_exported_folders(trained, tmp_path, capsys):
    d = _exported(trained, tmp_path / "s")
    assert cli.main(["bench", "scorer", "--scorers", str(d), "--json", str(tmp_path / "b.json")]) == 0
    r = json.loads((tmp_path / "b.json").read_text())[str(d)]
    assert r["kind"] == "pickable" and r["candidates"] == 40_960
    assert r["total_ms"] > 0 and r["encode_scene_ms"] > 0 and r["score_only_ms"] > 0


def test_scorer_on_dataset_reproduces_the_validation_auroc_of_the_exported_step(trained, tmp_path, capsys):
    data, work, _ = trained
    d = _exported(trained, tmp_path / "s")
    spec = importlib.util.spec_from_file_location("scorer_on_dataset", REPO_ROOT / "benchmarks/scorer_on_dataset.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    script.main([str(data), "--scorer", str(d), "--batch", "100", "--json", str(tmp_path / "r.json")])
    r = json.loads((tmp_path / "r.json").read_text())
    best = json.loads((work / "best.json").read_text())
    assert r["samples"] == 4 * 2 * 32 and set(r["per_class"]) <= set(synthetic.CLASSES)
    assert r["heads"]["pickable"]["auroc"] == pytest.approx(best["value"], abs=1e-6)
    assert sum(c["samples"] for c in r["per_class"].values()) == r["samples"]
    with pytest.raises(SystemExit, match=r"error: .*not an exported scorer"):
        script.main([str(data), "--scorer", str(tmp_path)])


def test_fine_tuning_on_a_frozen_encoder_keeps_the_convnet_and_records_its_start(trained, tmp_path, capsys):
    data, _, _ = trained
    start = _exported(trained, tmp_path / "start")
    before = Scorer.load(start).params
    c = tiny_config("pickable", data, num_epochs=1, init_from=str(start), freeze_encoder=True)
    result = train.train_and_evaluate(c, tmp_path / "w", log=lambda _: None)
    assert result.history[-1].heads["pickable"].auroc > 0.9
    export.export(tmp_path / "w", tmp_path / "out")
    after = Scorer.load(tmp_path / "out")
    assert after.meta["freeze_encoder"] is True
    assert (
        after.meta["init_from"]["weights_sha256"] == json.loads((start / "scorer.json").read_text())["weights_sha256"]
    )
    for name, layer in before.items():
        same = [
            np.array_equal(a, b)
            for a, b in zip(jax.tree.leaves(layer), jax.tree.leaves(after.params[name]), strict=True)
        ]
        if name.startswith("conv"):
            assert all(same), name
        elif name != "scene_proj":  # the tiny ConvNet's ReLUs may all be off, so no gradient reaches this one
            assert not any(same), name
    # The cached ConvNet features give what the whole network gives on the heightmaps.
    spec = after.spec
    batch = next(iter(ShardDataset(data, "val", 64)))
    features = train.SceneFeatures(spec, after.params)
    frozen = train._outputs(spec, True, after.params, features.inputs(batch)).logits
    whole = train._outputs(spec, False, after.params, train.batch_inputs(batch)).logits
    np.testing.assert_allclose(np.asarray(frozen), np.asarray(whole), rtol=1e-5, atol=1e-5)
    assert len(features) == len(set(batch.pile_seed.tolist()))
    # A changed start cannot resume the run; the encoder cannot be frozen without a start; the start must fit.
    args = ["train", "--config", "configs/pickable.py", "--workdir", str(tmp_path / "w"), f"--config.data_dir={data}"]
    tiny = [f"--config.model.{k}={tuple(v)}" for k, v in TINY_MODEL.items()]
    assert (
        cli.main(
            [
                *args,
                *tiny,
                "--config.batch_size=32",
                "--config.num_epochs=1",
                "--config.learning_rate=0.01",
                "--config.eval_batch_size=256",
                "--config.lr_schedule=constant",
            ]
        )
        == 2
    )
    assert "another optimizer (init_from" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="needs init_from"):
        train.train_and_evaluate(tiny_config("pickable", data, freeze_encoder=True), tmp_path / "x")
    with pytest.raises(
        ConfigError, match=r"another model than the config's \(mlp_features: \[32, 32\] -> \[16, 16\]\)"
    ):
        bad = tiny_config("pickable", data, init_from=str(start))
        bad.model.mlp_features = (16, 16)
        train.train_and_evaluate(bad, tmp_path / "y")
    meta = json.loads((start / "scorer.json").read_text())
    (start / "scorer.json").write_text(json.dumps({**meta, "gripper": "l_shape"}))
    with pytest.raises(ConfigError, match="trained for the 'l_shape' gripper, the dataset is of the 'i_shape'"):
        train.train_and_evaluate(tiny_config("pickable", data, init_from=str(start)), tmp_path / "z")
    assert not any((tmp_path / d).exists() for d in "xyz")


def test_learning_rate_schedules_and_optimizer_config_errors(trained, tmp_path):
    assert train.learning_rate_schedule(1e-3, "constant", 100) == 1e-3
    cosine = train.learning_rate_schedule(1e-3, "cosine", 100)
    assert float(cosine(0)) == pytest.approx(1e-3) and float(cosine(50)) == pytest.approx(5e-4)
    assert float(cosine(100)) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ConfigError, match=r"lr_schedule.*cosine"):
        train.learning_rate_schedule(1e-3, "linear", 100)
    data, _, _ = trained
    with pytest.raises(ConfigError, match="lr_schedule"):
        train.train_and_evaluate(tiny_config("pickable", data, lr_schedule="step"), tmp_path / "x", log=print)
    # A workdir of a constant-rate run refuses to resume with another optimizer (its state would not restore),
    # naming what changed and only that.
    work = tmp_path / "w"
    train.train_and_evaluate(tiny_config("pickable", data, num_train_steps=1), work, log=print)
    changes = (("lr_schedule", "cosine", '"constant" -> "cosine"'), ("weight_decay", 0.01, "0.0 -> 0.01"))
    for field, value, said in changes:
        with pytest.raises(ModelError) as e:
            train.train_and_evaluate(tiny_config("pickable", data, **{field: value}), work, log=print)
        assert f"holds a run of another optimizer ({field}: {said})," in str(e.value)
    # A cosine run's schedule length depends on the epochs and the batch size: they must stay on resume.
    cosine = tmp_path / "c"
    two_epochs = tiny_config("pickable", data, lr_schedule="cosine", num_epochs=2, num_train_steps=1)
    train.train_and_evaluate(two_epochs, cosine, log=print)
    with pytest.raises(ModelError, match=r"another optimizer \(num_epochs: 2 -> 3\)"):
        train.train_and_evaluate(tiny_config("pickable", data, lr_schedule="cosine", num_epochs=3), cosine, log=print)


def test_a_failed_start_writes_no_workdir_and_the_corrected_retry_trains(trained, tmp_path, capsys):
    data, _, _ = trained
    work = tmp_path / "w"
    cosine = {"lr_schedule": "cosine", "num_train_steps": 1}
    with pytest.raises(ConfigError, match="fewer samples than batch_size=100000"):
        train.train_and_evaluate(tiny_config("pickable", data, batch_size=100_000, **cosine), work, log=print)
    assert not work.exists()
    assert train.train_and_evaluate(tiny_config("pickable", data, **cosine), work, log=print).step == 1
    # A config.json without checkpoints (a failed start of an older version) holds nothing to resume.
    stale = tmp_path / "stale"
    stale.mkdir()
    (stale / "config.json").write_text(tiny_config("pickable", data, batch_size=100_000, **cosine).to_json())
    assert train.train_and_evaluate(tiny_config("pickable", data, **cosine), stale, log=print).step == 1
    # Damaged data stops `rb train` before it writes anything, naming the file.
    broken = tmp_path / "broken"
    shutil.copytree(data, broken)
    scene = dataset.scene_path(broken, 101)
    scene.write_bytes(scene.read_bytes()[:100])
    args = ["train", "--workdir", str(tmp_path / "x"), f"--config.data_dir={broken}", "--config.batch_size=16"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert f"rb: error: {scene} is damaged (" in err and "rerun the `rb generate" in err
    assert not (tmp_path / "x").exists()


SHIPPED = [("pickable", "i_shape"), ("pickable", "l_shape"), ("reorientable", "i_shape"), ("reorientable", "l_shape")]


@pytest.mark.parametrize(("kind", "gripper"), SHIPPED)
def test_shipped_default_scorers_load_and_score(kind, gripper):
    from learn.scorer import default_dir
    from sim import objects

    scorer = Scorer.load(kind=kind, gripper=gripper)
    assert (scorer.kind, scorer.gripper, scorer.classes) == (kind, gripper, tuple(objects.TARGET_CLASSES))
    assert scorer.meta["val_metrics"][f"val/{kind}/auroc"] > 0.5
    for f in ("dataset.json", "best.json", "metrics.jsonl", "curves.png"):
        assert (default_dir(kind, GRIPPERS[gripper]) / f).is_file(), f
    rng = np.random.default_rng(0)
    q = rng.normal(size=(16, 4))
    cands = np.concatenate(
        [rng.uniform([0.3, -0.3, 0.02], [0.7, 0.3, 0.2], (16, 3)), q / np.linalg.norm(q, axis=1)[:, None]], 1
    )
    args = (np.zeros((128, 128)), 0, np.array([0.5, 0.0, 0.05, 1, 0, 0, 0]), cands, np.zeros(3), np.array([0, 0, 1.0]))
    s = scorer.score(*args)
    assert s.validity.shape == (16,) and np.isfinite(s.validity).all() and ((s.validity >= 0) & (s.validity <= 1)).all()
    assert s.validity.std() > 0  # the candidates' poses matter
    np.testing.assert_array_equal(scorer.score(*args).validity, s.validity)


def test_world_frame_grasp_features_match_numpy_and_old_specs_default_to_off():
    from learn import models
    from rbcore.geometry import random_quat, rotate

    rng = np.random.default_rng(0)
    spec = ModelSpec(kind="reorientable", num_classes=3, grasp_world=True, **TINY_MODEL)
    init = np.concatenate([rng.uniform(0.2, 0.7, (5, 3)), random_quat(rng, 5)], 1)
    cand = np.concatenate([rng.uniform(0.2, 0.7, (5, 3)), random_quat(rng, 5)], 1)
    point, axis = rng.normal(0, 0.05, (5, 3)), rng.normal(size=(5, 3))
    params = models.init_params(spec, jax.random.key(0))
    args = (jnp.zeros(5, jnp.int32), init, cand, point, axis)
    f = np.asarray(models.apply(spec, params, *args, method=ScorerNet.candidate_features))
    base = 3 + 2 * 9 + 6
    assert f.shape == (5, base + 12)
    unit = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    center, scale = np.asarray(spec.position_center), spec.position_scale
    for k, pose in enumerate((init, cand)):
        world = np.stack([pose[i, :3] + rotate(pose[i, 3:], point[i]) for i in range(5)])
        world_axis = np.stack([rotate(pose[i, 3:], unit[i]) for i in range(5)])
        np.testing.assert_allclose(f[:, base + 6 * k : base + 6 * k + 3], (world - center) / scale, atol=1e-5)
        np.testing.assert_allclose(f[:, base + 6 * k + 3 : base + 6 * k + 6], world_axis, atol=1e-5)
    off = {k: v for k, v in spec.to_json().items() if k != "grasp_world"}
    assert ModelSpec.from_json(off).grasp_world is False  # scorer.json written before the option existed
    narrow = models.param_shapes(ModelSpec.from_json(off))["cand_proj"]["kernel"].shape
    assert models.param_shapes(spec)["cand_proj"]["kernel"].shape == (narrow[0] + 12, narrow[1])


def test_grasp_world_trains_from_a_config_override(trained, tmp_path):
    data, _, _ = trained
    c = tiny_config("pickable", data, num_epochs=1, num_train_steps=3)
    c.model.grasp_world = True
    result = train.train_and_evaluate(c, tmp_path / "w", log=lambda _: None)
    assert result.step == 3
    assert cli.main(["export", str(tmp_path / "w"), "--out", str(tmp_path / "x")]) == 0
    scorer = Scorer.load(tmp_path / "x", kind="pickable")
    assert scorer.spec.grasp_world
    batch = next(iter(ShardDataset(data, "val", 8)))
    s = scorer.score(
        batch.heightmap[0],
        int(batch.class_id[0]),
        batch.init_pose[0],
        batch.candidate_pose,
        batch.grasp_point,
        batch.grasp_axis,
    )
    assert s.pickable.shape == (8,) and np.all(np.isfinite(s.pickable))
