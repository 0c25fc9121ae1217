"""The Ray executor (issue 19): shipped code and assets, one set-up per worker, byte-identical datasets, a worker
killed mid-run, a driver killed and resumed, and the command line's one-line errors (these without Ray too).

Every test with Ray shares one local cluster of 2 CPUs (module fixture), started with the runtime environment the
executor sends a remote cluster, so the workers import the shipped copy of the code and assets, not the checkout.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rb import cli, datagen, executors
from rbcore.dataset import SPLITS, load_npz, read_manifest, shard_paths
from rbcore.errors import ConfigError
from rbcore.folder_lock import LOCK_FILE

TINY = {  # 4 pickable units of 16 samples: 2 train piles, 1 val, 1 test
    "train_seeds": (0, 2),
    "val_seeds": (900, 901),
    "test_seeds": (1000, 1001),
    "targets_per_pile": 1,
    "candidates_per_unit": 8,
    "grasps_per_candidate": 2,
    "shard_size": 16,
}


def _tiny_config():
    c = datagen.default_pickable_config()
    for k, v in TINY.items():
        setattr(c, k, v)
    return c


def _overrides() -> list[str]:
    return [f"--config.{k}={v}".replace(" ", "") for k, v in TINY.items()]


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster of 2 CPUs with the shipped runtime environment; yields its address."""
    ray = pytest.importorskip("ray")
    ctx = ray.init(num_cpus=2, runtime_env=executors.runtime_env(), log_to_driver=False)
    yield ctx.address_info["address"]
    ray.shutdown()


@pytest.fixture(scope="module")
def local_dataset(tmp_path_factory):
    """The tiny dataset made by the process pool: the reference every Ray-made one must equal byte for byte."""
    out = tmp_path_factory.mktemp("local")
    datagen.generate(out, "pickable", _tiny_config(), workers=2, progress=False)
    return out


def _files(root: Path) -> dict[str, bytes]:
    """Every file of a dataset but the writers' lock (which holds the last writer's process id)."""
    files = (p for p in sorted(root.rglob("*")) if p.is_file() and p.name != LOCK_FILE)
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in files}


def _assert_same_bytes(a: Path, b: Path) -> None:
    fa, fb = _files(a), _files(b)
    assert sorted(fa) == sorted(fb)
    differ = [name for name in fa if fa[name] != fb[name]]
    assert not differ, f"files differ: {differ}"


def test_workers_run_the_shipped_code_and_assets_and_set_up_once(cluster):
    def where(_):
        import rb
        from rbcore import paths

        return os.getpid(), rb.__file__, str(paths.objects_dir().resolve()), os.environ["RB_TEST_SETUPS"]

    def setup():
        os.environ["RB_TEST_SETUPS"] = str(int(os.environ.get("RB_TEST_SETUPS", "0")) + 1)

    with executors.RayExecutor().pool(setup) as pool:
        rows = list(pool.map(where, range(8)))
    repo = str(Path(__file__).resolve().parents[1])
    assert all(not f.startswith(repo) and not d.startswith(repo) for _, f, d, _ in rows)
    assert all(Path(d, "003_cracker_box").is_dir() for _, _, d, _ in rows)
    assert len({pid for pid, *_ in rows}) <= 2  # workers are reused: MuJoCo imported, caches filled, once each
    assert {n for *_, n in rows} == {"1"}  # the pool's initializer ran once per worker process


def test_a_dataset_made_on_ray_is_byte_identical_to_the_process_pools(cluster, local_dataset, tmp_path):
    out = tmp_path / "ray"
    summary = datagen.generate(out, "pickable", _tiny_config(), executor=executors.RayExecutor(), progress=False)
    assert summary["executor"] == "ray" and summary["workers"] == 2 and summary["generated"] == 4
    _assert_same_bytes(local_dataset, out)


def test_a_worker_killed_mid_run_loses_and_repeats_no_unit(cluster, tmp_path):
    marker = tmp_path / "killed"

    def unit(i):
        if i == 3 and not marker.exists():
            marker.touch()
            os._exit(1)  # the worker process dies mid-unit, as under kill -9
        return i

    with executors.RayExecutor().pool() as pool:
        assert list(pool.map(unit, range(6))) == list(range(6))
        assert sorted(pool.as_completed(unit, [(i,) for i in range(6)])) == list(range(6))
    assert marker.exists()


def _ray_workers() -> list[int]:
    """PIDs of this user's Ray worker processes that are running a task (their title names it)."""
    pids = []
    for p in Path("/proc").iterdir():
        try:
            if p.name.isdigit() and p.stat().st_uid == os.getuid():
                title = (p / "cmdline").read_bytes().split(b"\0")[0]
                if title.startswith(b"ray::_ray_call"):
                    pids.append(int(p.name))
        except OSError:
            continue
    return pids


@pytest.mark.slow
def test_a_worker_killed_during_generate_leaves_the_same_dataset(cluster, local_dataset, tmp_path):
    import threading

    killed: list[int] = []

    def kill_one():
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline:
            busy = _ray_workers()
            if busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.05)

    thread = threading.Thread(target=kill_one)
    thread.start()
    out = tmp_path / "ray"
    datagen.generate(out, "pickable", _tiny_config(), executor=executors.RayExecutor(), progress=False)
    thread.join()
    assert killed
    _assert_same_bytes(local_dataset, out)


def _generate(out: Path, address: str) -> list[str]:
    return [sys.executable, "-m", "rb.cli", "generate", "pickable", "--out", str(out), "--executor", "ray",
            "--ray-address", address, *_overrides()]  # fmt: skip


def test_a_driver_killed_and_rerun_resumes_to_the_same_dataset(cluster, local_dataset, tmp_path):
    out = tmp_path / "ray"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    first = subprocess.Popen(_generate(out, cluster), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and first.poll() is None:
            if (out / "manifest.json").is_file() and read_manifest(out)["counts"]["units_done"] >= 1:
                break
            time.sleep(0.1)
        assert first.poll() is None, "the run ended before it could be killed"
    finally:
        first.kill()
        first.wait()
    # The shards on disk are the record of done units; the manifest can lag one shard behind when the kill falls
    # between a shard's rename and the manifest's update.
    done = sum(len(load_npz(p, ["units"])["units"]) for s in SPLITS for p in shard_paths(out, s))
    assert 1 <= done < 4
    rerun = subprocess.run(_generate(out, cluster), env=env, capture_output=True, text=True, check=True)
    summary = json.loads(rerun.stdout)
    assert summary["kept_from_before"] == done and summary["generated"] == 4 - done
    _assert_same_bytes(local_dataset, out)


def test_eval_on_ray_records_what_the_process_pool_records(cluster, tmp_path, capsys):
    args = ["eval", "--tasks", "1:2", "--direct-only", "--no-report"]
    assert cli.main([*args, "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert cli.main([*args, "--executor", "ray", "--out", str(tmp_path / "ray")]) == 0
    capsys.readouterr()
    timings = {"wall_s", "task_planning_s", "task_execution_s", "planning_s", "execution_s"}

    def records(folder):
        rows = [json.loads(line) for line in (tmp_path / folder / "results.jsonl").read_text().splitlines()]
        return sorted(({k: v for k, v in r.items() if k not in timings} for r in rows), key=lambda r: r["task"])

    assert len(records("ray")) == 3 and records("ray") == records("local")
    # The piles were simulated by the workers and saved by the driver, in the evaluation folder.
    assert sorted(p.name for p in (tmp_path / "ray" / "piles" / "eval").iterdir()) == ["pile_001001.json"]
    assert "ray cluster of 2 CPUs" in (tmp_path / "ray" / "runs.jsonl").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--executor", "dask"], "unknown executor 'dask'; known: local, ray"),
        (["--executor", "ray", "--ray-address", "not an address"], "bad --ray-address 'not an address'"),
        (["--executor", "ray", "--workers", "2"], "--workers is for --executor local"),
        (["--ray-address", "auto"], "--ray-address needs --executor ray"),
    ],
)
def test_bad_executor_options_fail_in_one_line(tmp_path, capsys, args, message):
    assert cli.main(["generate", "pickable", "--out", str(tmp_path / "d"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()


def test_without_ray_the_executor_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'reorientbot\[ray\]'"):
        executors.make("ray")
