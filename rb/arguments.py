"""What the ``rb`` parsers share: bounds on numeric options, the parser class, and ``--config-help``.

A value out of its bounds is a :class:`rbcore.errors.ConfigError` raised while parsing, so that ``rb`` prints one
line naming the option and what is valid, before any work starts (``rb run --seed -1`` used to fail deep inside
numpy with a traceback). Nothing here imports MuJoCo or JAX: ``rb --help`` must work where neither can load.
"""

import argparse
import itertools
import math
import re
import sys
from collections.abc import Sequence
from typing import Any

from rbcore.errors import ConfigError

CONFIG_HELP = "--config-help"


class BoundedAction(argparse.Action):
    """Stores a number within the bounds of its subclass (made by :func:`bounded`); raises :class:`ConfigError`
    naming the option otherwise. Defaults are not checked: they are the code's own values, not the user's."""

    low: float = -math.inf
    high: float | None = None
    above = False  # strictly above low
    below = False  # strictly below high

    @classmethod
    def valid(cls) -> str:
        """What is valid, as the error message says it."""
        if cls.high is None:
            return f"must be {'>' if cls.above else '>='} {cls.low:g}"
        return f"must be in {'(' if cls.above else '['}{cls.low:g}, {cls.high:g}{')' if cls.below else ']'}"

    def __call__(self, parser, namespace, values, option_string=None):
        v: Any = values
        too_low = v <= self.low if self.above else v < self.low
        too_high = self.high is not None and (v >= self.high if self.below else v > self.high)
        if too_low or too_high or not math.isfinite(v):
            raise ConfigError(f"{option_string} {self.valid()}, got {v:g}")
        setattr(namespace, self.dest, v)


def bounded(low: float, high: float | None = None, *, above: bool = False, below: bool = False) -> type[BoundedAction]:
    """The argparse action of a number in ``[low, high]`` (``above``: ``> low``; ``below``: ``< high``), e.g.
    ``action=bounded(0)`` for a seed, ``bounded(1)`` for a count of processes."""
    return type("Bounded", (BoundedAction,), {"low": low, "high": high, "above": above, "below": below})


class Parser(argparse.ArgumentParser):
    """argparse with two helps for the user: a value read as an option gets a hint, and ``--config-help`` asks for
    none of the options a run requires.

    argparse reads a value that begins with '-' and is not a number (``--task -5:front``) as another option and
    says only "expected one argument"; the message then says to attach the value with '='. Subparsers are of this
    class too (argparse makes them of their parent's).
    """

    _argv: Sequence[str] = ()

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """Parses as argparse does, keeping ``args`` for :meth:`error`; with ``--config-help`` among them no option
        is required (the config is printed and the command exits before any would be used)."""
        self._argv = list(sys.argv[1:] if args is None else args)
        if CONFIG_HELP not in self._argv:
            return super().parse_known_args(self._argv, namespace)
        required = [a for a in self._actions if a.required and a.option_strings]
        for a in required:
            a.required = False
        try:
            return super().parse_known_args(self._argv, namespace)
        finally:
            for a in required:
                a.required = True

    def error(self, message: str):  # type: ignore[override]
        """Exits with argparse's usage and message, and the '=' hint where a value was read as an option."""
        m = re.match(r"argument (?:\S+/)?(--?[\w-]+): expected one argument", message)
        if m:
            flag = m.group(1)
            argv = list(self._argv)
            value = next((b for a, b in itertools.pairwise(argv) if a == flag and b.startswith("-")), None)
            if value is not None:
                message += f" ({value!r} begins with '-', so it was read as an option: write {flag}={value})"
        super().error(message)


def add_config_help(parser: argparse.ArgumentParser) -> None:
    """Adds ``--config-help`` to a command that takes ``--config.FIELD=VALUE`` overrides."""
    parser.add_argument(
        CONFIG_HELP,
        action="store_true",
        dest="config_help",
        help="print the config's fields and values (its defaults, with any --config.FIELD=VALUE applied) and exit",
    )


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """``--executor`` and ``--ray-address`` of a command whose units run on :mod:`rb.executors` (named here, so that
    building the parser imports no executor)."""
    parser.add_argument(
        "--executor",
        default="local",
        metavar="NAME",
        help="where the units run: local (default: a process pool of --workers) or ray (a Ray cluster; "
        "pip install 'reorientbot[ray]')",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="with --executor ray: the cluster's head, HOST:PORT or auto (the one `ray start` began on this node); "
        "default: a cluster of this machine for this run",
    )
