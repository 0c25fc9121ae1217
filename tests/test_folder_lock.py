"""One run per output folder (:mod:`rbcore.folder_lock`): refused while held, free once the holder dies."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rbcore import folder_lock
from rbcore.dataset_writer import DatasetWriter
from rbcore.errors import FolderBusyError

HOLD = textwrap.dedent(
    """
    import sys
    import time

    from rbcore import folder_lock

    with folder_lock.locked(sys.argv[1]):
        print("held", flush=True)
        time.sleep(600)
    """
)


def test_a_held_folder_is_refused_naming_the_holder_and_freed_when_it_dies(tmp_path):
    out = tmp_path / "d"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline() == "held\n"  # type: ignore[union-attr]
        refused = rf"{out} is in use by another run \(PID {holder.pid}, holding"
        with pytest.raises(FolderBusyError, match=refused), folder_lock.locked(out):
            pass
    finally:
        holder.kill()
        holder.wait()
    with folder_lock.locked(out) as path:
        assert path.read_text() == f"{os.getpid()}\n"
        # A folder holding only its lock file is still a new folder to the dataset writer.
        DatasetWriter(out, "pickable", {}, "i_shape", ["a"], 4, {"train": [0]}).close()
