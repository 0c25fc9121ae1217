"""The asset build's progress lines: one per finished step with its wall time, and an estimate of coacd's time.

Convex decomposition is the one long step of a build and cannot report from inside coacd, so the build says how
long it may take before it starts. None of these lines goes into the build log that ``meta.json`` records: they
hold wall times, and a class folder must be byte-identical for the same input. :mod:`sim.assets_build` uses them.
"""

import time
from collections.abc import Callable

N_STEPS = 7  # load, clean, repair, decompose, mass properties and files, upright, write

# coacd's wall time (s) at 16,384 faces and threshold 0.05 on a 2-core machine: convex shapes at the low end (a
# sphere 0.7 s, 004_sugar_box 5.9 s), concave ones at the high end (a torus 62 s, 025_mug 610 s, the slowest seen).
_REFERENCE_FACES = 16_384
_REFERENCE_THRESHOLD = 0.05
_REFERENCE_SECONDS = (1.0, 610.0)
# The time grows slower than the face count (a torus and 004_sugar_box take 2.2x and 2.7x as long at 4x the faces);
# below the reference a concave shape's time is mostly its shape's (025_mug decimated to 2,048 faces ran past 400 s),
# so the high end does not fall. A lower threshold means more, smaller parts to search (halving it from 0.05: a torus
# at 5,000 faces 28 -> 65 s, 004_sugar_box 5.9 -> 42 s).
_FACES_EXPONENT = 0.7
_THRESHOLD_EXPONENT = 1.5


def coacd_seconds(n_faces: int, threshold: float) -> tuple[float, float]:
    """A (low, high) estimate of coacd's wall time (s) for a mesh of ``n_faces`` faces at ``threshold``."""
    faces = n_faces / _REFERENCE_FACES
    thresh = (_REFERENCE_THRESHOLD / threshold) ** _THRESHOLD_EXPONENT
    low, high = _REFERENCE_SECONDS
    return low * faces**_FACES_EXPONENT * thresh, high * max(1.0, faces) ** _FACES_EXPONENT * thresh


def coacd_estimate(n_faces: int, threshold: float) -> str:
    """The line said before coacd starts: what it decomposes and how long that may take."""
    low, high = coacd_seconds(n_faces, threshold)
    return (
        f"coacd: convex decomposition of {n_faces} faces at threshold {threshold:g}; estimate: {_duration(low)} to "
        f"{_duration(high)} on a 2-core machine (from the face count and the threshold; convex shapes take the "
        "least, concave ones the most)"
    )


def _duration(seconds: float) -> str:
    """A rough human duration: 'under 1 s', '40 s', '6 min', '2.5 h'."""
    if seconds < 0.5:
        return "under 1 s"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class Steps:
    """Logs a line per finished build step with its wall time."""

    def __init__(self, name: str, log: Callable[[str], None]) -> None:
        self._name, self._log = name, log
        self._k = 0
        self._t0 = self._last = time.perf_counter()

    def done(self, step: str, detail: str) -> float:
        """Logs step ``step`` as done with ``detail``; returns the seconds since the build started."""
        now = time.perf_counter()
        self._k += 1
        self._log(
            f"[{self._name}] step {self._k}/{N_STEPS} {step}: {detail} ({now - self._last:.1f} s; "
            f"{now - self._t0:.1f} s in all)"
        )
        self._last = now
        return now - self._t0
