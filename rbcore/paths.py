"""Locations of the repository's data folders."""

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def assets_dir() -> Path:
    """The assets folder: ``$RB_ASSETS`` if set, else ``<repo>/assets``."""
    return Path(os.environ.get("RB_ASSETS", REPO_ROOT / "assets"))


def objects_dir() -> Path:
    """Folder holding one sub-folder per registered object class."""
    return assets_dir() / "objects"


def panda_dir() -> Path:
    """Folder holding the Panda and gripper MJCF files."""
    return assets_dir() / "panda"


def configs_dir() -> Path:
    """The shipped config files: ``<repo>/configs`` in a checkout (and an editable install); ``rb/configs`` in an
    installed wheel, where pyproject.toml's ``package-dir`` puts them (a top-level ``configs`` package would claim a
    name that other distributions use)."""
    packaged = REPO_ROOT / "rb" / "configs"
    return packaged if packaged.is_dir() else REPO_ROOT / "configs"
