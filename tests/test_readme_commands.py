"""Every `drift-data …` / `drift …` line in the README names a real command, real flags and
no more positional arguments than the command takes: a renamed flag fails here, not in a
new user's shell (issue 15)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from drift.cli import app as drift_app
from pipeline.cli import app as data_app

README = Path(__file__).resolve().parents[1] / "README.md"
APPS = {"drift-data": data_app, "drift": drift_app}


def readme_commands() -> list[str]:
    """The command lines of the README's shell blocks (comments and continuations folded)."""
    lines: list[str] = []
    for block in re.findall(r"```(?:bash|sh|console)?\n(.*?)```", README.read_text(), re.S):
        text = re.sub(r"\\\n\s*", " ", block)
        for line in text.splitlines():
            line = line.split(" #", 1)[0].strip().removeprefix("$ ")
            if line.split(" ", 1)[0] in APPS:
                lines.append(line)
    return lines


def _check(line: str) -> None:
    words = shlex.split(line)
    # typer ships its own click: its classes are told apart by param_type_name
    group = typer.main.get_command(APPS[words[0]])
    commands = getattr(group, "commands", {})
    if len(words) == 1 or words[1].startswith("-"):
        return  # `drift-data --version`, `drift --help`
    cmd = commands.get(words[1])
    assert cmd is not None, f"{words[0]} has no command {words[1]!r}"
    opts = {
        o: p
        for p in cmd.params
        if p.param_type_name == "option"
        for o in (*p.opts, *p.secondary_opts)
    }
    n_args = sum(
        (p.nargs if p.nargs > 0 else 99) for p in cmd.params if p.param_type_name == "argument"
    )
    positional, rest = 0, words[2:]
    while rest:
        w = rest.pop(0)
        if w.startswith("--"):
            name = w.split("=", 1)[0]
            assert name in opts, f"{words[0]} {words[1]} has no flag {name}"
            if not opts[name].is_flag and "=" not in w and not opts[name].count:
                rest.pop(0)  # the flag's value
        else:
            positional += 1
    assert positional <= n_args, f"{words[0]} {words[1]}: {positional} arguments, takes {n_args}"


def test_the_readme_has_commands_to_check() -> None:
    assert len(readme_commands()) >= 20


@pytest.mark.parametrize("line", readme_commands())
def test_a_readme_command_matches_its_cli(line: str) -> None:
    _check(line)


def test_the_check_catches_a_renamed_flag() -> None:
    with pytest.raises(AssertionError, match="no flag --report-dirr"):
        _check("drift-data filter-challenge dataset --report-dirr reports/challenge")
    with pytest.raises(AssertionError, match="takes"):
        _check("drift-data stats dataset extra")
