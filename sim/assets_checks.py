"""The asset pipeline's checks on what it is given: names, masses and poses it rejects, inputs it only warns about,
and the rule that keeps the shipped YCB classes from being replaced by accident.

Rejections raise :class:`rbcore.errors.AssetError` before any work; warnings are build-log lines beginning with
``warning:`` (:mod:`sim.assets_build` records them in ``meta.json`` and returns them in its report), for inputs that
build but are probably wrong: a mass or a mesh in the wrong units, or a mesh whose native +z is not its up axis.
"""

import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rbcore.errors import AssetError
from sim.objects import YCB_CLASSES

# MJCF names and file names allow '-', and YCB's own ids use it (063-a_marbles); a leading '-' would read as an
# option on the command line, and '/' or '.' would reach outside the objects folder.
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
NAME_RULE = "1-64 letters, digits, underscores or hyphens, starting with a letter or digit"

# Densities of solid household objects lie well inside this range (kg/m^3): foam ~20, the shipped pitcher ~70,
# water 1000, steel 7850, lead 11340; outside it the mass is rarely in kg or the mesh rarely in metres.
DENSITY_RANGE = (10.0, 20_000.0)
# A mesh that settles this far (deg) from its nominal upright pose does not stand on its native -z side: the
# shipped classes settle within 5 deg; 022_windex_bottle, registered as it comes, 130.6 deg.
MAX_UPRIGHT_TILT_DEG = 45.0


def check_name(name: str) -> None:
    """Rejects names that are not safe folder / MJCF identifiers."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise AssetError(f"invalid object name {name!r}: use {NAME_RULE}")


def check_mass(mass: float) -> float:
    """Returns the mass as a float or rejects a non-positive / non-finite one."""
    try:
        m = float(mass)
    except (TypeError, ValueError) as exc:
        raise AssetError(f"mass must be a positive number of kg, got {mass!r}") from exc
    if not math.isfinite(m) or m <= 0.0:
        raise AssetError(f"mass must be a positive number of kg, got {mass!r}")
    return m


def check_quat(quat: Sequence[float]) -> np.ndarray:
    """The upright orientation as a (4,) array, or rejects one that is not a unit wxyz quaternion."""
    q = np.asarray(quat, dtype=float)
    if q.shape != (4,) or not np.isfinite(q).all() or abs(np.linalg.norm(q) - 1.0) > 1e-6:
        raise AssetError(f"upright_quat must be a unit (4,) wxyz quaternion, got {list(quat)}")
    return q


def check_replace(names: Sequence[str], out_root: Path, *, force: bool, replace_shipped: bool) -> None:
    """Rejects building classes that exist without ``force``, and replacing a shipped YCB class without
    ``replace_shipped``.

    A YCB id names the YCB object everywhere (its mass, whether it is a target), in whichever folder it lies, so
    replacing one, even from its own mesh with other parameters, is asked for explicitly.
    """
    existing = [n for n in names if (out_root / n).exists()]
    if existing and not force:
        raise AssetError(
            f"object class {existing[0]!r} already exists in {out_root}; pass force=True (--force) to rebuild it"
        )
    shipped = [n for n in existing if n in YCB_CLASSES]
    if shipped and not replace_shipped:
        raise AssetError(
            f"{', '.join(shipped)} {'is a shipped class' if len(shipped) == 1 else 'are shipped classes'} in "
            f"{out_root}; replacing {'it' if len(shipped) == 1 else 'them'} needs replace_shipped=True "
            "(--replace-shipped) as well as force"
        )


def density_warning(mass: float, volume: float) -> str | None:
    """A warning line where ``mass / volume`` is no plausible density, else None."""
    low, high = DENSITY_RANGE
    density = mass / volume
    if low <= density <= high:
        return None
    return (
        f"warning: density {density:.3g} kg/m^3 (mass {mass:g} kg / volume {volume * 1e6:.3g} cm^3) is outside "
        f"{low:g}-{high:g} kg/m^3: is the mass in kg and the mesh in metres?"
    )


def upright_warning(tilt_deg: float) -> str | None:
    """A warning line where the settled upright pose is far from the nominal one, else None."""
    if tilt_deg <= MAX_UPRIGHT_TILT_DEG:
        return None
    return (
        f"warning: the object settled {tilt_deg:.1f} deg from its nominal upright pose (more than "
        f"{MAX_UPRIGHT_TILT_DEG:g} deg): the nominal pose does not rest on a base (for a user mesh: is its +z axis "
        "up?); 'upright' goals use the settled pose"
    )
