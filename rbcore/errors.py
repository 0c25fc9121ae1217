"""The one exception hierarchy of reorientbot.

Every error a user can cause derives from :class:`RbError`; messages say what was wrong and what is valid.
"""

from collections.abc import Iterable


class RbError(Exception):
    """Base class of all reorientbot errors."""


class ConfigError(RbError):
    """A configuration value or command-line argument is invalid."""


class AssetError(RbError):
    """An asset (mesh, MJCF, registry entry) is missing or invalid."""


class SceneError(RbError):
    """A scene, pile or task cannot be built as requested."""


class RenderError(RbError):
    """Rendering is unavailable or failed."""


def unknown(kind: str, name: object, known: Iterable[object]) -> str:
    """Formats the message for an unknown name, listing the valid ones."""
    listed = ", ".join(str(k) for k in known)
    return f"unknown {kind} {name!r}; known: {listed}"


class DatasetError(RbError):
    """A labelled dataset folder is missing, corrupt, or holds another run's data."""


class ModelError(RbError):
    """Model weights or their description are missing, corrupt, or do not match."""


class PlanError(RbError):
    """Input the motion planner cannot use: non-finite joint values, poses or grasps."""


def require_finite(what: str, values) -> None:
    """Raises :class:`PlanError` naming ``what`` when any of ``values`` is NaN or infinite (MuJoCo would not
    notice: a NaN configuration collides with nothing, and newer versions crash on it)."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(v)):
        raise PlanError(f"{what} must be finite, got {np.array2string(v, precision=4)}")


class FolderBusyError(RbError):
    """An output folder is in use by another running process."""
