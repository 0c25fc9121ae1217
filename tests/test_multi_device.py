"""Several local devices (issue 20): settling and training on 4 simulated CPU devices give one device's results.

XLA's device count is fixed when JAX starts, so the 4-device checks run in one subprocess started with
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (:func:`_on_four_devices`, which prints its results as JSON);
the other tests of this process keep their one CPU device. That subprocess compiles two MJX settle programs (one
per mesh, ~25 s each on 2 busy cores) and trains three tiny runs (~1 min in all).

Tolerances: on the CPU, settling is compared exactly (each device runs the one-device program on its slots, and a
drop's result depends only on its release pose). Training sums the gradients of a batch's four quarters in another
order than one device does, so its losses may differ in the last bits and the drift through Adam grows with the
steps: losses within ``LOSS_RTOL`` (1e-8 relative seen after 48 steps), ranking metrics within one or two samples.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from learn import synthetic, train
from rb import cli
from rbcore.dataset_loader import ShardDataset
from rbcore.errors import ConfigError
from rbcore.paths import REPO_ROOT
from sim import devices, drops, settle_batched, settle_engines

CLASS = "036_wood_block"  # the cheapest class to compile
N_DROPS = 18  # over 4 devices: parts of 5, 5, 4, 4 drops
SLOTS = 2  # per device: every slot is refilled
QUEUE = 4  # drops per device per call: the parts of 5 take two calls, those of 4 one (then an empty queue)
STEPS_PER_EPOCH = 24  # 12 piles x 2 targets x 32 samples / batches of 32
LOSS_RTOL = 1e-5
AUROC_ATOL = 1e-3  # a few swapped pairs of the 256 validation samples' ranking
RATE_ATOL = 2 / 256  # accuracy, f1: two of the 256 validation samples


def _settle_config(n_devices: int):
    c = settle_engines.default_config()
    c.name, c.devices, c.mjx.batch, c.mjx.queue = "mjx", n_devices, SLOTS, QUEUE
    return c


def _train_config(data_dir, n_devices: int, **fields):
    c = train.default_config()
    c.kind, c.data_dir, c.batch_size, c.eval_batch_size, c.learning_rate = "pickable", str(data_dir), 32, 256, 1e-2
    c.model.channels, c.model.mlp_features = (4,) * 6, (32, 32)
    c.num_epochs, c.devices = 2, n_devices
    for k, v in fields.items():
        c[k] = v
    return c


def _error(call) -> str:
    try:
        call()
    except ConfigError as e:
        return str(e)
    return ""


def _on_four_devices(root: str) -> None:
    """Run in the 4-device subprocess: prints JSON of the settle results, the training histories, the placement
    of a trained state and the errors of counts that do not fit."""
    import jax

    from learn.data_parallel import data_parallel
    from learn.models import init_params

    assert len(jax.local_devices()) == 4, jax.local_devices()
    out: dict = {}
    poses = drops.random_drop_poses(CLASS, N_DROPS, np.random.default_rng(0))
    for n in (4, 1):
        engine = settle_engines.make_engine(_settle_config(n))
        r = engine.settle(CLASS, poses)
        out[f"settle_{n}"] = {k: getattr(r, k).tolist() for k in ("poses", "settled", "left_table", "time_to_rest")}
        out[f"stages_{n}"] = [list(s) for s in engine.for_class(CLASS).stage_log]
    data = synthetic.write_synthetic(
        Path(root) / "data", "pickable", {"train": list(range(12)), "val": list(range(100, 104))}
    )
    quiet = lambda _: None  # noqa: E731
    one = train.train_and_evaluate(_train_config(data, 1), Path(root) / "one", log=quiet)
    # One epoch on 4 devices, then the second resumed from its checkpoint on 2.
    four = train.train_and_evaluate(_train_config(data, 4, num_train_steps=STEPS_PER_EPOCH), Path(root) / "r", quiet)
    two = train.train_and_evaluate(_train_config(data, 2), Path(root) / "r", log=quiet)
    out["train"] = {k: [m.flat() for m in r.history] for k, r in (("one", one), ("four", four), ("two", two))}
    out["resumed_at"] = two.start_step
    # One step of the jitted step on a split batch: the state it returns stays whole on every device.
    c = _train_config(data, 4)
    spec = train.model_spec(c, len(synthetic.CLASSES))
    tx, train_step, _ = train.make_steps(spec, c.learning_rate, c.length_loss_weight)
    parallel = data_parallel(4, c.batch_size)
    params = init_params(spec, jax.random.key(0))
    state = parallel.put_state(train.TrainState(step=jax.numpy.array(0), params=params, opt_state=tx.init(params)))
    batch = next(iter(ShardDataset(data, "train", c.batch_size)))
    state, _ = train_step(state, *parallel.put_batch((train.batch_inputs(batch), train.batch_targets(batch, c.kind))))
    leaves = jax.tree_util.tree_leaves(state)
    out["state_replicated"] = all(x.sharding.is_fully_replicated and len(x.sharding.device_set) == 4 for x in leaves)
    out["errors"] = {
        "settle_5": _error(lambda: settle_engines.make_engine(_settle_config(5))),
        "train_5": _error(lambda: train.train_and_evaluate(_train_config(data, 5), Path(root) / "e5", quiet)),
        "train_3": _error(lambda: train.train_and_evaluate(_train_config(data, 3), Path(root) / "e3", quiet)),
    }
    print(json.dumps(out))


@pytest.fixture(scope="module")
def four(tmp_path_factory):
    """The JSON of :func:`_on_four_devices`, run once for the module."""
    root = tmp_path_factory.mktemp("four_devices")
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO_ROOT),
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip(),
    }
    code = f"from tests.test_multi_device import _on_four_devices; _on_four_devices({str(root)!r})"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO_ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_settling_on_four_devices_is_one_device_in_order(four):
    """18 drops, each device settling its contiguous part in 2 refilled slots: every field as on one device."""
    for field in ("poses", "settled", "left_table", "time_to_rest"):
        np.testing.assert_array_equal(four["settle_4"][field], four["settle_1"][field], err_msg=field)
    assert all(four["settle_1"]["settled"]), "every drop comes to rest: results that are all timeouts compare alike"
    poses = drops.random_drop_poses(CLASS, N_DROPS, np.random.default_rng(0))
    final = np.array(four["settle_4"]["poses"])
    assert np.all(np.linalg.norm(final[:, :2] - poses[:, :2], axis=1) < 0.15)  # in order: each near its release
    # Two calls of the 4-device program (the parts of 5 need a second queue), each its 8 slots busy at first and
    # then 1 + 1 drops; one device runs 5 calls of 4 + 4 + 4 + 4 + 2 drops.
    assert [s[:2] for s in four["stages_4"]] == [[4 * SLOTS, 4 * SLOTS], [4 * SLOTS, 2]]
    assert [s[:2] for s in four["stages_1"]] == [[SLOTS, SLOTS]] * 5


def test_training_on_four_devices_matches_one_device_and_resumes_on_two(four):
    """The same data and seed order: the metrics of each epoch as on one device, within float-sum noise; the
    checkpoint of 4 devices resumes on 2."""
    one, four_, two = (four["train"][k] for k in ("one", "four", "two"))
    assert [r["step"] for r in one] == [STEPS_PER_EPOCH, 2 * STEPS_PER_EPOCH]
    assert [r["step"] for r in four_] == [STEPS_PER_EPOCH] and [r["step"] for r in two] == [2 * STEPS_PER_EPOCH]
    assert four["resumed_at"] == STEPS_PER_EPOCH
    for ref, got in ((one[0], four_[0]), (one[1], two[0])):
        assert set(got) == set(ref)
        for k in ("train/loss", "val/loss"):
            np.testing.assert_allclose(got[k], ref[k], rtol=LOSS_RTOL, err_msg=k)
        np.testing.assert_allclose(got["val/pickable/auroc"], ref["val/pickable/auroc"], atol=AUROC_ATOL)
        for k in ("val/pickable/accuracy", "val/pickable/f1"):
            np.testing.assert_allclose(got[k], ref[k], atol=RATE_ATOL, err_msg=k)
    assert one[1]["val/pickable/auroc"] > 0.9, "the runs learn: metrics of untrained models would compare alike"
    assert four["state_replicated"]


def test_device_counts_that_do_not_fit_are_refused(four):
    errors = four["errors"]
    assert "devices=5: this host has 4 local JAX devices" in errors["settle_5"]
    assert "config.devices=5: this host has 4 local JAX devices" in errors["train_5"]
    assert "use 0 (all of them) or 1 to 4" in errors["train_5"]
    assert "config.batch_size=32 does not split over 3 devices" in errors["train_3"]


def test_device_counts_are_checked_before_any_work(tmp_path):
    """On this process's one CPU device: a negative count, or more than there are, names the field and what is
    valid, before anything is compiled or written."""
    for count in (-1, 2):
        with pytest.raises(ConfigError, match=rf"^devices={count}: this host has 1 local JAX devices \(.*\); use 0"):
            settle_engines.make_engine(_settle_config(count))
    with pytest.raises(ConfigError, match="devices must be an integer"):
        devices.choose(1.5, ["a"], "devices", "local JAX devices")  # type: ignore[arg-type]
    assert devices.choose(0, ["a", "b"], "devices", "x") == ["a", "b"]
    assert devices.choose(1, ["a", "b"], "devices", "x") == ["a"]
    data = synthetic.write_synthetic(tmp_path / "data", "pickable", {"train": [0, 1], "val": [100]})
    with pytest.raises(ConfigError, match=r"^config.devices=2: this host has 1 local JAX devices"):
        train.train_and_evaluate(_train_config(data, 2), tmp_path / "work", log=lambda _: None)
    assert not (tmp_path / "work").exists()
    assert cli.main(["train", "--config", "configs/pickable.py", f"--config.data_dir={data}", "--workdir",
                     str(tmp_path / "cli"), "--config.devices=-1"]) == 2  # fmt: skip
    assert cli.main(["bench", "settle", "--devices", "3", "--n", "2", "--batch", "2"]) == 2


def test_device_parts_are_contiguous_and_in_order():
    for n, k in ((18, 4), (3, 4), (0, 2), (8, 1)):
        parts = settle_batched.device_parts(n, k)
        assert len(parts) == k
        assert np.concatenate([np.arange(n)[p] for p in parts]).tolist() == list(range(n))
        sizes = [p.stop - p.start for p in parts]
        assert max(sizes) - min(sizes) <= 1 and sizes == sorted(sizes, reverse=True)


def test_warp_on_several_devices_needs_as_many_gpus():
    """Warp has one CPU device: without a CUDA GPU, devices is 0 or 1, and a named device is one device."""
    pytest.importorskip("warp", reason="warp-lang is not installed (pip install 'reorientbot[warp]')")
    from sim import settle_warp

    c = settle_engines.default_config()
    c.name, c.warp.batch, c.warp.queue = "warp", 2, 2
    if settle_warp.wp.get_cuda_device_count() == 0:
        c.devices = 2
        with pytest.raises(ConfigError, match=r"devices=2: this host has 1 Warp device, its CPU device"):
            settle_engines.make_engine(c)
        c.devices = 0
        assert [str(d) for d in settle_engines.make_engine(c).devices] == ["cpu"]
    c.devices, c.warp.device = 2, "cpu"
    with pytest.raises(ConfigError, match="devices=2 with Warp device 'cpu': one named device is 0 or 1 devices"):
        settle_engines.make_engine(c)
