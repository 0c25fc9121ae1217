"""Where the work units of ``rb generate`` and ``rb eval`` run: this machine's process pool, or a Ray cluster.

An :class:`Executor` is chosen once, at the command line (:func:`make`), and passed down; the run loops open a
:class:`Pool` from it and only ``submit`` functions, ``map`` them in order or take results ``as_completed``. The
process that drives the run (the *driver*) keeps writing every result itself, so what is on disk, and how a killed
run resumes, does not depend on the executor; and as every unit is seeded on its own, neither do the results.

* ``local`` (the default): :func:`rbcore.process_pool.spawn_pool`, ``workers`` spawned processes that exit with
  the driver.
* ``ray``: each call is a Ray task (one CPU each) with ``max_retries`` retries, so a worker that dies mid-unit is
  replaced and its unit run again; the driver receives each result once. When this process connects to the cluster
  (no ``ray.init`` before), the workers get the driver's code and assets through a runtime environment
  (:func:`runtime_env`), so the nodes need the dependencies installed but no shared file system and no checkout.
  Data the driver reads from its own disk (piles) goes to the workers as arguments, through the object store
  (:meth:`Pool.share`). Ray reuses a worker process for many tasks, so a worker imports MuJoCo and fills its
  caches (compiled scenes) once, as a pool process does; a pool initializer runs once per worker process and pool.
"""

from __future__ import annotations

import os
import re
import uuid
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as _as_completed
from dataclasses import dataclass
from typing import Any

from rbcore import paths
from rbcore.errors import ConfigError, unknown
from rbcore.process_pool import spawn_pool

EXECUTORS = ("local", "ray")
INSTALL_RAY = "pip install 'reorientbot[ray]'"
MAX_RETRIES = 3  # Ray's retries of a task whose worker died (not of a task that raised: that is the unit's error)
ADDRESS = re.compile(r"(ray://)?[A-Za-z0-9.\-]+:\d{1,5}")  # HOST:PORT of a head node (or its client server)
SHIPPED_PACKAGES = ("rbcore", "sim", "plan", "learn", "rb")  # the code the workers import


_SCALARS = (int, float, str, bytes, bool, type(None))  # small enough to send with each call


class Pool(ABC):
    """Workers open for one stage of a run; a context manager that closes them."""

    @abstractmethod
    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Runs ``fn(*args)`` in a worker; arguments from :meth:`share` arrive as the object they stand for."""

    def share(self, obj: Any) -> Any:
        """A handle of ``obj`` to pass to :meth:`submit` (top-level arguments only), sent to the workers once
        however many calls take it."""
        return obj

    def map(self, fn: Callable[..., Any], items: Iterable[Any]) -> Iterator[Any]:
        """``fn(item)`` for every item, all submitted at once, results in the items' order."""
        futures = [self.submit(fn, it) for it in items]
        for f in futures:
            yield f.result()

    def as_completed(self, fn: Callable[..., Any], items: Iterable[Sequence[Any]]) -> Iterator[Any]:
        """``fn(*item)`` for every item, results as they finish; an argument that is one object in several items
        (a pile that several units use) is shared (:meth:`share`), so it is sent once."""
        items = list(items)
        counts = Counter(id(a) for it in items for a in it if not isinstance(a, _SCALARS))
        handles = {id(a): self.share(a) for it in items for a in it if counts.get(id(a), 0) > 1}
        args = [tuple(handles.get(id(a), a) for a in it) for it in items]
        for f in _as_completed([self.submit(fn, *it) for it in args]):
            yield f.result()

    def __enter__(self) -> Pool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:  # noqa: B027 (a pool without resources has nothing to close)
        """Releases the workers."""


class Executor(ABC):
    """Opens pools of workers; ``workers`` is how many units run at once (for the summaries)."""

    name: str

    @property
    @abstractmethod
    def workers(self) -> int: ...

    @abstractmethod
    def pool(self, initializer: Callable[..., Any] | None = None, initargs: tuple = ()) -> Pool:
        """Workers that run ``initializer(*initargs)`` once each before their first call."""


class _ProcessPool(Pool):
    def __init__(self, pool: ProcessPoolExecutor):
        self._pool = pool

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self._pool.submit(fn, *args)

    def close(self) -> None:
        self._pool.shutdown()


@dataclass(frozen=True)
class LocalExecutor(Executor):
    """``n`` spawned processes on this machine (:func:`rbcore.process_pool.spawn_pool`)."""

    n: int
    name: str = "local"

    @property
    def workers(self) -> int:
        return self.n

    def pool(self, initializer: Callable[..., Any] | None = None, initargs: tuple = ()) -> Pool:
        return _ProcessPool(spawn_pool(self.n, initializer, initargs))


_INITIALISED: set[str] = set()  # the pools whose initializer has run in this (Ray worker) process


def _ray_call(token: str, initializer: Callable[..., Any] | None, initargs: tuple, fn: Callable, *args: Any) -> Any:
    """A Ray task: the pool's initializer once per worker process, then the call."""
    if initializer is not None and token not in _INITIALISED:
        initializer(*initargs)
        _INITIALISED.add(token)
    return fn(*args)


class _RayPool(Pool):
    def __init__(self, remote: Any, initializer: Callable[..., Any] | None, initargs: tuple):
        import ray

        self._remote = remote
        self._token = uuid.uuid4().hex
        self._initializer = initializer
        self._initargs = ray.put(initargs)  # resolved by Ray: a top-level argument of every task

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        ref = self._remote.remote(self._token, self._initializer, self._initargs, fn, *args)
        return ref.future()

    def share(self, obj: Any) -> Any:
        import ray

        return ray.put(obj)


def runtime_env() -> dict[str, Any]:
    """What the driver sends every worker: its code (the packages of :data:`SHIPPED_PACKAGES`) and its assets
    folder as the workers' working directory (``$RB_ASSETS = .``), so that a node needs only the dependencies."""
    import importlib

    modules = [os.path.dirname(importlib.import_module(p).__file__ or "") for p in SHIPPED_PACKAGES]
    return {
        "py_modules": modules,
        "working_dir": str(paths.assets_dir()),
        "env_vars": {"RB_ASSETS": "."},
        "excludes": ["__pycache__", "*.pyc", "sources"],
    }


@dataclass(frozen=True)
class RayExecutor(Executor):
    """Ray tasks on the cluster at ``address`` (``auto``: the one ``ray start`` began on this node; empty: a
    cluster of this machine, started for this run), or on the one this process already connected to."""

    address: str = ""
    name: str = "ray"

    def _connect(self) -> None:
        import ray

        if ray.is_initialized():
            return
        # A cluster of other nodes gets the code and assets shipped; one started here shares this file system.
        env = runtime_env() if self.address else None
        try:
            ray.init(address=self.address or None, runtime_env=env, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise ConfigError(f"cannot connect to the Ray cluster at --ray-address {self.address!r}: {e}") from None

    @property
    def workers(self) -> int:
        import ray

        self._connect()
        return int(ray.cluster_resources().get("CPU", 1))

    def pool(self, initializer: Callable[..., Any] | None = None, initargs: tuple = ()) -> Pool:
        import ray

        self._connect()
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_ray_call)
        return _RayPool(remote, initializer, initargs)


def make(name: str, workers: int | None = None, ray_address: str | None = None) -> Executor:
    """The executor of ``--executor NAME``: ``local`` with ``workers`` processes (default: all cores), or ``ray``
    at ``ray_address``; raises ConfigError for an unknown name, a Ray address without Ray, or Ray not installed."""
    if name not in EXECUTORS:
        raise ConfigError(unknown("executor", name, EXECUTORS))
    if name == "local":
        if ray_address:
            raise ConfigError("--ray-address needs --executor ray")
        return LocalExecutor(workers or os.cpu_count() or 1)
    if workers is not None:
        raise ConfigError("--workers is for --executor local; a Ray cluster runs one unit per CPU it has")
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray: {INSTALL_RAY}") from None
    address = (ray_address or "").strip()
    if address and address != "auto" and not ADDRESS.fullmatch(address):
        raise ConfigError(f"bad --ray-address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    return RayExecutor(address)
