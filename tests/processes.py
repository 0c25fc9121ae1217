"""Process-tree helpers of the kill tests (Linux ``/proc``): which processes descend from a PID, which still run."""

import os
import signal
import time
from pathlib import Path


def _stat(pid: int) -> list[str] | None:
    """Fields of ``/proc/<pid>/stat`` after the command name (state first), or None if there is no such process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2 :].split()


def descendants(pid: int) -> dict[int, str]:
    """Every process below ``pid``: PID -> start time (clock ticks), which tells a reused PID apart."""
    children: dict[int, list[int]] = {}
    starts: dict[int, str] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (fields := _stat(int(entry))) is not None:
            children.setdefault(int(fields[1]), []).append(int(entry))
            starts[int(entry)] = fields[19]
    out: dict[int, str] = {}
    todo = list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out[p] = starts[p]
        todo += children.get(p, [])
    return out


def running(procs: dict[int, str]) -> list[int]:
    """The processes of ``procs`` (from :func:`descendants`) that still run: not gone, not a zombie, same start."""
    out = []
    for pid, start in procs.items():
        fields = _stat(pid)
        if fields is not None and fields[0] not in "ZX" and fields[19] == start:
            out.append(pid)
    return out


def wait_gone(procs: dict[int, str], timeout: float) -> list[int]:
    """Waits up to ``timeout`` s for ``procs`` to end; returns those still running (and then kills them)."""
    deadline = time.monotonic() + timeout
    while (left := running(procs)) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


def wait_for(condition, timeout: float, what: str) -> None:
    """Polls ``condition()`` until true; raises AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.1)
