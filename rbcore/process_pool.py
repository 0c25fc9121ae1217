"""Process pools whose workers exit when the process that started them dies.

A ``kill -9`` of a main process runs no cleanup: its pool workers stay blocked in a pipe read or write (each
holds both ends of the pool's queues, so no EOF ever comes) and keep multiprocessing's resource tracker alive
with them; every kill-and-resume cycle adds more. Workers of :func:`spawn_pool` watch their parent instead: on
Linux the kernel sends them SIGKILL when it dies (``prctl(PR_SET_PDEATHSIG)``); elsewhere a daemon thread polls
:func:`os.getppid`. Once the workers are gone the resource tracker reads EOF and exits too.

Linux delivers the signal when the *thread* that started a worker ends, and a pool starts workers lazily from
the thread that calls ``submit`` / ``map``: feed a pool from a thread that outlives it (the main thread, as every
caller here does).
"""

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
POLL_S = 0.5  # the fallback watch's period


def _kernel_watch() -> bool:
    """Asks Linux to SIGKILL this process when its parent dies; False where prctl is unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _poll_parent(parent_pid: int) -> None:
    """Exits the process once it has been re-parented (its parent died)."""
    while os.getppid() == parent_pid:
        time.sleep(POLL_S)
    os._exit(1)


def exit_with_parent(parent_pid: int) -> None:
    """Makes this process exit when ``parent_pid`` (its parent) dies: the kernel's watch, else a polling thread.

    Args:
      parent_pid: The PID of the parent as the parent saw it, so that a parent that died before this call
        (the child already re-parented) is caught too.
    """
    if not _kernel_watch():
        threading.Thread(target=_poll_parent, args=(parent_pid,), daemon=True, name="parent-watch").start()
    if os.getppid() != parent_pid:
        os._exit(1)


def _init_worker(parent_pid: int, initializer: Callable[..., Any] | None, initargs: tuple) -> None:
    """Pool worker initializer: the parent watch, then the caller's initializer."""
    exit_with_parent(parent_pid)
    if initializer is not None:
        initializer(*initargs)


def spawn_pool(
    workers: int, initializer: Callable[..., Any] | None = None, initargs: tuple = ()
) -> ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned (not forked) processes that exit when this process dies.

    Spawned, because a forked child would inherit this process's threads' locks (JAX, MuJoCo's thread pool)
    in whatever state they were. ``initializer(*initargs)`` runs in each worker after its parent watch is set.
    """
    return ProcessPoolExecutor(
        workers,
        mp_context=get_context("spawn"),
        initializer=_init_worker,
        initargs=(os.getpid(), initializer, initargs),
    )
