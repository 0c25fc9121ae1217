"""What a benchmark of ``rb bench`` is, and how one runs: the table in :mod:`rb.bench` holds these entries.

A benchmark declares the options it reads, so that ``rb bench NAME --help`` shows only those and the function is
called with exactly them (as keyword arguments named after each option's ``dest``). Nothing here imports JAX or
MuJoCo: the ``rb`` parser lists the benchmarks on every start.
"""

import argparse
import contextlib
import importlib
import inspect
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rb.arguments import Parser, add_config_help
from rb.config import apply_overrides, describe, load_config, shipped_config
from rbcore.errors import ConfigError


@dataclass(frozen=True)
class Arg:
    """One option of a benchmark: its flag, help, and the other keywords of ``ArgumentParser.add_argument``."""

    flag: str
    help: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    @property
    def dest(self) -> str:
        """The keyword argument the benchmark's function receives the value as."""
        return str(self.kwargs.get("dest") or self.flag.lstrip("-").replace("-", "_"))


def arg(flag: str, help: str, **kwargs: Any) -> Arg:
    """An :class:`Arg` (``arg("--n", "piles", type=int, default=32)``); its metavar is the flag's name, also where
    ``dest`` differs (for an option that takes a value: no ``action``, or an action class such as
    :func:`rb.arguments.bounded`'s)."""
    if "dest" in kwargs and not isinstance(kwargs.get("action"), str):
        kwargs.setdefault("metavar", flag.lstrip("-").upper())
    return Arg(flag, help, kwargs)


@dataclass(frozen=True)
class Benchmark:
    """A benchmark: ``rb bench NAME`` parses ``args``, loads ``config`` and calls ``function``.

    ``function`` receives each option's value as a keyword argument named by its ``dest``; also ``config`` (the
    loaded config with ``--config.FIELD=VALUE`` overrides applied) where ``config`` is set, and ``overrides`` (the
    override strings, to record them) where the function has a parameter of that name. It returns a JSON-ready dict.

    ``config`` is a config file (then ``--config FILE`` replaces it) or ``module:function``, a function returning
    the ConfigDict (imported when the benchmark runs); None: the benchmark takes no config and refuses overrides.
    """

    name: str
    help: str
    function: Callable[..., dict]
    args: tuple[Arg, ...] = ()
    config: str | None = None

    @property
    def config_file(self) -> bool:
        """Whether ``config`` is a file (not ``module:function``)."""
        return self.config is not None and ":" not in self.config

    def parser(self) -> argparse.ArgumentParser:
        """The parser of ``rb bench NAME``'s options."""
        if self.config_file:
            overrides = f"Overrides: --config.FIELD=VALUE (fields of {self.config} or of --config FILE)."
        elif self.config is not None:
            overrides = f"Overrides: --config.FIELD=VALUE (fields of {self.config.replace(':', '.')}())."
        else:
            overrides = "Takes no --config overrides."
        p = Parser(prog=f"rb bench {self.name}", description=f"{self.help}. {overrides}")
        for a in self.args:
            default = a.kwargs.get("default")
            shown = f" (default {default})" if default not in (None, False, "", []) and "default" not in a.help else ""
            p.add_argument(a.flag, help=a.help + shown, **a.kwargs)
        if self.config_file:
            p.add_argument("--config", default=self.config, help=f"config file (default {self.config})")
        if self.config is not None:
            add_config_help(p)
        p.add_argument("--json", default=None, help="also write the result to this file")
        return p

    def _config(self, ns: argparse.Namespace, overrides: Sequence[str]) -> tuple[Any, str]:
        """(The config with ``overrides`` applied, where it came from) of parsed options ``ns``."""
        assert self.config is not None
        if self.config_file:  # the default is the shipped file, wherever rb runs
            base = load_config(shipped_config(ns.config) if ns.config == self.config else ns.config)
            return apply_overrides(base, list(overrides)), ns.config
        module, _, function = self.config.partition(":")
        base = getattr(importlib.import_module(module), function)()
        return apply_overrides(base, list(overrides)), f"{module}.{function}()"

    def config_help(self, argv: Sequence[str], overrides: Sequence[str]) -> str | None:
        """The resolved config as ``--config-help`` prints it (:func:`rb.config.describe`) where ``argv`` asks for
        it; None otherwise."""
        ns = self.parser().parse_args(list(argv))
        if not getattr(ns, "config_help", False):
            return None
        return describe(*self._config(ns, overrides))

    def arguments(self, argv: Sequence[str], overrides: Sequence[str]) -> tuple[dict[str, Any], str | None]:
        """Parses ``argv`` (the options after the name) and loads the config: (the function's keyword arguments,
        the --json path or None)."""
        ns = self.parser().parse_args(list(argv))
        kwargs: dict[str, Any] = {a.dest: getattr(ns, a.dest) for a in self.args}
        if self.config is None:
            if overrides:
                raise ConfigError(f"`rb bench {self.name}` takes no --config overrides")
        else:
            kwargs["config"] = self._config(ns, overrides)[0]
        if "overrides" in inspect.signature(self.function).parameters:
            kwargs["overrides"] = list(overrides)
        return kwargs, ns.json

    def call(self, argv: Sequence[str], overrides: Sequence[str]) -> tuple[dict, str | None]:
        """Runs the benchmark on ``argv`` and ``overrides`` (:meth:`arguments`): (its result, the --json path)."""
        kwargs, json_path = self.arguments(argv, overrides)
        return self.function(**kwargs), json_path


@dataclass(frozen=True)
class Script:
    """An analysis tool kept as a script under ``benchmarks/`` (run with ``python PATH --help``)."""

    path: str
    help: str


def progress(*parts: object) -> None:
    """A benchmark's progress line, on stderr: stdout carries only the result's JSON (``rb bench NAME | jq``)."""
    print(*parts, file=sys.stderr, flush=True)


class Stages:
    """A benchmark's progress through a few long stages, as a tqdm bar on stderr naming the stage under way, so that
    minutes of compilation are not silent: ``with stages.stage("compile"): ...``, once per stage, in order."""

    def __init__(self, name: str, total: int):
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=name, unit="stage", file=sys.stderr)

    @contextlib.contextmanager
    def stage(self, what: str) -> Iterator[None]:
        """Shows ``what`` while the block runs, and counts it done after; the bar closes after the last stage."""
        self._bar.set_postfix_str(what)
        yield
        self._bar.update()
        if self._bar.n >= self._bar.total:
            self._bar.close()


def machine() -> dict:
    """The machine a result came from (JAX devices where JAX is installed)."""
    info: dict[str, object] = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    try:
        import jax

        info["jax_devices"] = [str(d) for d in jax.devices()]
    except Exception as e:  # benchmarks still run without JAX
        info["jax_devices"] = f"unavailable: {e}"
    return info


def stamp(name: str, result: dict) -> dict:
    """A result with the benchmark's name, the date and the machine in front (the result's keys win)."""
    return {"benchmark": name, "date": time.strftime("%Y-%m-%d"), "machine": machine(), **result}
