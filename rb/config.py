"""Config files and command-line overrides (ml_collections ConfigDicts).

A config file is a Python file under ``configs/`` defining ``get_config() -> ConfigDict``. Overrides use dotted
paths and Python literals: ``--config.batch_size=512``, ``--config.shelf.center=(0.3,0.5)``; each value must
match the type of the field it replaces, and unknown fields are errors that list the valid ones.

The shipped configs (:func:`rbcore.paths.configs_dir`) are found wherever ``rb`` runs: a command's default is
:func:`shipped_config`, never a path relative to the working folder.
"""

import ast
import importlib.util
from collections.abc import Sequence
from pathlib import Path

from ml_collections import ConfigDict

from rbcore.errors import ConfigError
from rbcore.paths import configs_dir


def _shipped_names() -> list[str]:
    return sorted(x.stem for x in configs_dir().glob("*.py") if not x.name.startswith("_"))


def shipped_config(name: str) -> Path:
    """The shipped config file of a name: ``piles``, ``piles.py`` or ``configs/piles.py`` ->
    ``<configs_dir>/piles.py``; raises ConfigError listing the shipped ones for an unknown name."""
    parts = Path(name).parts
    stem = Path(*parts[1:]) if parts[:1] == ("configs",) and len(parts) > 1 else Path(name)
    p = configs_dir() / (stem if stem.suffix == ".py" else f"{stem}.py")
    if not p.is_file():
        raise ConfigError(f"config file {name!r} not found; configs/ has: {', '.join(_shipped_names())}")
    return p


def load_config(path: str | Path) -> ConfigDict:
    """Loads ``get_config()`` from a config file: a path (relative to the working folder) where it exists, else a
    shipped config's name (``piles``, ``configs/piles.py``: :func:`shipped_config`)."""
    p = Path(path)
    if not p.is_file():
        if p.is_absolute():
            raise ConfigError(f"config file {str(path)!r} not found")
        p = shipped_config(str(path))
    spec = importlib.util.spec_from_file_location(f"rb_config_{p.stem}", p)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot import config file {p}")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        raise ConfigError(f"config file {p} failed to load: {type(e).__name__}: {e}") from e
    if not hasattr(module, "get_config"):
        raise ConfigError(f"config file {p} defines no get_config()")
    config = module.get_config()
    if not isinstance(config, ConfigDict):
        raise ConfigError(f"get_config() in {p} returned {type(config).__name__}, not a ConfigDict")
    return config


def _parse_value(text: str, current: object, key: str) -> object:
    if isinstance(current, str):
        return text
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        if isinstance(current, bool) and text.lower() in ("true", "false"):
            return text.lower() == "true"
        raise ConfigError(f"--config.{key}={text}: not a Python literal (expected {type(current).__name__})") from None
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"--config.{key}={text}: expected True or False")
        return value
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(current, tuple) and isinstance(value, list):
        value = tuple(value)
    if current is not None and not isinstance(value, type(current)):
        raise ConfigError(f"--config.{key}={text}: expected {type(current).__name__}, got {type(value).__name__}")
    return value


def apply_overrides(config: ConfigDict, overrides: Sequence[str]) -> ConfigDict:
    """Applies ``key.sub=value`` overrides in place and returns the config."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, text = item.split("=", 1)
        node = config
        parts = key.split(".")
        for i, part in enumerate(parts):
            if not isinstance(node, ConfigDict) or part not in node:
                where = ".".join(parts[:i]) or "the config"
                valid = ", ".join(sorted(node.keys())) if isinstance(node, ConfigDict) else "(not a group)"
                raise ConfigError(f"unknown config field {key!r}: {where} has {valid}")
            if i < len(parts) - 1:
                node = node[part]
        last = parts[-1]
        with node.unlocked():
            node[last] = _parse_value(text, node[last], key)
    return config


def split_overrides(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Separates ``--config.key=value`` (and ``--config.key value``) items from the other arguments."""
    rest: list[str] = []
    overrides: list[str] = []
    it = iter(range(len(argv)))
    skip = False
    for i in it:
        if skip:
            skip = False
            continue
        arg = argv[i]
        if arg.startswith("--config."):
            body = arg[len("--config.") :]
            if "=" not in body:
                if i + 1 >= len(argv):
                    raise ConfigError(f"{arg} needs a value")
                body = f"{body}={argv[i + 1]}"
                skip = True
            overrides.append(body)
        else:
            rest.append(arg)
    return rest, overrides


def _fields(config: ConfigDict, prefix: str = "") -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = []
    for key, value in config.items():
        if isinstance(value, ConfigDict):
            out += _fields(value, f"{prefix}{key}.")
        else:
            out.append((f"{prefix}{key}", value))
    return out


def describe(config: ConfigDict, source: str) -> str:
    """Every field of a config as ``FIELD = VALUE`` lines under a header naming ``source``, for ``--config-help``:
    the names ``--config.FIELD=VALUE`` accepts, found otherwise only through the unknown-field error."""
    fields = _fields(config)
    width = max((len(k) for k, _ in fields), default=0)
    lines = [f"{source}: {len(fields)} fields (override with --config.FIELD=VALUE)"]
    lines += [f"  {k:<{width}} = {v!r}" for k, v in fields]
    return "\n".join(lines)
