"""The window settle test: an object is at rest when its pose stops changing over whole time windows.

Velocity thresholds do not work (resting objects keep micro-rocking), so every ``window`` seconds the current
poses are compared with those at the previous window boundary; a body is settled once ``n_windows``
consecutive windows each moved it less than ``pos_tol`` metres and ``rot_tol`` radians.
"""

from dataclasses import dataclass

import numpy as np

from rbcore.geometry import quat_angle


@dataclass(frozen=True)
class SettleParams:
    """Parameters of the window settle test.

    Attributes:
      window: Window length in seconds of sim time.
      pos_tol: Largest position change (m) over one window that still counts as at rest.
      rot_tol: Largest rotation change (rad) over one window that still counts as at rest.
      n_windows: Consecutive quiet windows needed.
      horizon: Maximum sim time (s) before giving up (the drop is then flagged as timed out).
    """

    window: float = 0.1
    pos_tol: float = 5e-4
    rot_tol: float = float(np.deg2rad(0.5))
    n_windows: int = 2
    horizon: float = 4.0


# The drops' test (labels, every settle engine): one quiet window instead of two. Measured on 1,000 drops of each
# of the six classes in both drop physics, it stops a drop 15 % of the steps sooner and leaves >= 99.8 % of them on
# the same face as two windows (docs/BENCHMARKS.md, "Fewer steps per drop"); a drop's trajectory is unchanged, only
# its stop. Piles and the executed robot's settles keep two windows (SettleParams()): a pile's objects lean on each
# other and creep, which a shorter quiet time lets through.
DROP_SETTLE = SettleParams(n_windows=1)


class WindowSettle:
    """Host-side (numpy) settle tracker for a set of free bodies of one MuJoCo C simulation.

    Call :meth:`update` once per window with the poses (n, 7); it returns the settled mask (n,).
    """

    def __init__(self, n_bodies: int, params: SettleParams = SettleParams()):
        self.params = params
        self.prev: np.ndarray | None = None
        self.quiet = np.zeros(n_bodies, dtype=int)

    def update(self, poses: np.ndarray) -> np.ndarray:
        """Feeds the poses (n, 7) at a window boundary; returns which bodies are settled, (n,) bool."""
        poses = np.asarray(poses, dtype=float)
        if self.prev is not None:
            dp = np.linalg.norm(poses[:, :3] - self.prev[:, :3], axis=-1)
            dr = quat_angle(poses[:, 3:], self.prev[:, 3:])
            still = (dp < self.params.pos_tol) & (dr < self.params.rot_tol)
            self.quiet = np.where(still, self.quiet + 1, 0)
        self.prev = poses.copy()
        return self.quiet >= self.params.n_windows

    def reset(self) -> None:
        """Forgets the history (e.g. after the scene was changed by hand)."""
        self.prev = None
        self.quiet[:] = 0
