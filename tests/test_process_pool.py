"""Pool workers exit when their parent is killed (:mod:`rbcore.process_pool`), by either watch."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.processes import descendants, wait_gone

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")

# The parent: a pool of 2 busy workers. Spawned workers run this file's top level too, so the switch to the
# polling watch reaches them.
PARENT = textwrap.dedent(
    """
    import os
    import sys
    import time

    from rbcore import process_pool

    if os.environ.get("RB_TEST_WATCH") == "poll":
        process_pool._kernel_watch = lambda: False


    def watch_name():
        time.sleep(0.5)
        return process_pool._kernel_watch.__name__


    if __name__ == "__main__":
        pool = process_pool.spawn_pool(2)
        names = {f.result() for f in [pool.submit(watch_name) for _ in range(2)]}
        busy = [pool.submit(time.sleep, 600) for _ in range(4)]
        print("ready", *sorted(names), flush=True)
        time.sleep(600)
    """
)


@pytest.mark.parametrize("watch", ["kernel", "poll"])
def test_workers_exit_when_the_parent_is_killed(tmp_path, watch):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    env = {**os.environ, "RB_TEST_WATCH": watch, "PYTHONPATH": str(Path(__file__).parents[1])}
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = parent.stdout.readline().split()  # type: ignore[union-attr]
        assert line == ["ready", "<lambda>" if watch == "poll" else "_kernel_watch"]
        procs = descendants(parent.pid)
        assert len(procs) >= 2  # the workers (and the resource tracker)
    finally:
        parent.kill()
        parent.wait()
    assert wait_gone(procs, timeout=5) == []
