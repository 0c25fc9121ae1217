"""The README's example commands: every `rb ...` line of its code blocks parses, with its config overrides, and the
`rb run` / `rb demo` examples solve their tasks.

A ``[...]`` group of a line is optional: the line is checked with every group and with none (``...`` dropped).
"""

import shlex

import pytest

from rb import bench, cli
from rb.config import split_overrides
from rbcore.paths import REPO_ROOT


def _variants(tokens: list[str]) -> list[list[str]]:
    """The command with all of its ``[...]`` groups and without any (the same list once where it has none)."""
    full, bare, depth = [], [], 0
    for t in tokens:
        opens, closes = t.startswith("["), t.endswith("]")
        depth += opens
        word = t.removeprefix("[").removesuffix("]")
        if word and word != "...":
            full.append(word)
            if not depth:
                bare.append(word)
        depth -= closes
    return [full] if full == bare else [full, bare]


def readme_commands() -> list[list[str]]:
    """The argument lists (after ``rb``) of every ``rb`` command in README.md's bash blocks, in order, each once."""
    text = (REPO_ROOT / "README.md").read_text()
    commands = []
    for block in text.split("```bash\n")[1:]:
        for line in block.split("```", 1)[0].splitlines():
            tokens = shlex.split(line, comments=True)
            while tokens:  # `a && b`: each command on its own
                n = tokens.index("&&") if "&&" in tokens else len(tokens)
                if tokens[0] == "rb":
                    commands += [v for v in _variants(tokens[1:n]) if v not in commands]
                tokens = tokens[n + 1 :]
    return commands


COMMANDS = readme_commands()


def test_the_readme_has_its_examples():
    assert len(COMMANDS) > 25 and ["demo"] in COMMANDS
    assert {c[0] for c in COMMANDS} >= {"assets", "generate", "show", "run", "eval", "demo", "train", "bench"}


@pytest.mark.parametrize("argv", COMMANDS, ids=" ".join)
def test_every_rb_example_of_the_readme_parses_with_its_overrides(argv, capsys):
    rest, overrides = split_overrides(argv)
    args = cli.build_parser().parse_args(rest)  # a bad option exits (SystemExit), failing the test
    if args.command == "bench" and args.what:
        bench.get(args.what).arguments(args.options, overrides)  # its options, config and overrides
    elif overrides:
        assert getattr(args, "takes_overrides", False), f"`rb {args.command}` takes no --config overrides"
        assert cli.main([*argv, "--config-help"]) == 0, capsys.readouterr().err  # each field exists
    capsys.readouterr()


RUNS = [c for c in COMMANDS if c[0] in ("run", "demo")]


@pytest.mark.slow
@pytest.mark.parametrize("argv", RUNS, ids=" ".join)
def test_the_readme_run_and_demo_examples_solve_their_tasks(argv, tmp_path, capsys):
    # `rb run --task 1000:front --gripper l_shape --method heuristic` (all of a line's options) placed nothing.
    out = ["--no-pictures"] if argv[0] == "run" else ["--out", str(tmp_path)]
    assert cli.main([*argv, *out]) == 0
    text = capsys.readouterr().out
    assert "success 1/1" in text, text
