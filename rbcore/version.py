"""The code version recorded in every generated artefact."""

import functools
import subprocess

from rbcore import __version__
from rbcore.paths import REPO_ROOT


def _git(*args: str) -> str:
    """Stripped stdout of ``git -C REPO_ROOT ARGS``; raises OSError or SubprocessError when git fails."""
    cmd = ["git", "-C", str(REPO_ROOT), *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=5).stdout.strip()


@functools.cache
def code_version() -> str:
    """``<package version>+g<commit>`` (``-dirty`` with local changes), or the package version outside git."""
    try:
        commit = _git("rev-parse", "--short=10", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+g{commit}{'-dirty' if dirty else ''}"
