"""One run per output folder: an exclusive ``flock`` on a lock file in the folder, held for the run.

Two data generators on one dataset folder would write the same ``shard_<k>.npz.tmp`` names, and the second one's
opening of the folder would delete the first one's temporary files. The lock is the kernel's, tied to the open
file: it ends with its process however that ends, so a killed run leaves no stale lock. The file stays; it holds
the last holder's PID, read only to name the holder when the lock is refused.
"""

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rbcore.errors import FolderBusyError

LOCK_FILE = ".rb.lock"


@contextmanager
def locked(folder: str | Path, what: str = "run") -> Iterator[Path]:
    """Holds the lock of ``folder`` (created if missing) for the ``with`` block; yields the lock file's path.

    Args:
      folder: The output folder.
      what: What takes the lock, for the refusal message (e.g. ``"rb generate"``).

    Raises:
      FolderBusyError: Another process holds the lock; the message names the folder and the holder's PID.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            raise FolderBusyError(
                f"{folder} is in use by another {what} (PID {holder or 'unknown'}, holding {path}); wait for it "
                "to finish or stop it, or choose another output folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock
