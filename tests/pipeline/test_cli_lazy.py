"""``drift-data CMD`` loads only CMD's layer (pipeline/cli.py's ``COMMANDS`` table)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.main import get_command

from pipeline import cli


def _names(app: object) -> set[str]:
    return set(get_command(app).commands)  # type: ignore[arg-type, attr-defined]


def test_the_command_table_names_what_each_module_registers() -> None:
    modules = set(cli.COMMANDS.values())
    for module in modules:
        wanted = {c for c, m in cli.COMMANDS.items() if m == module}
        assert _names(cli.build_app([module])) == wanted, module
    assert _names(cli.app) == set(cli.COMMANDS)


# what a command's process has imported when it exits (run in a child: this process has
# imported everything already)
_PROBE = """
import json, sys
sys.argv = ["drift-data", *sys.argv[1:]]
from pipeline.cli import main
try:
    main()
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


def _loaded(*argv: str) -> set[str]:
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, check=True
    )
    return set(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("command", ["extract", "inspect"])
def test_an_io_command_leaves_the_later_stages_libraries_unloaded(command: str) -> None:
    loaded = _loaded(command, "--help")
    assert cli.COMMANDS[command] in loaded
    assert not loaded & {"scipy", "numba", "polars", "torch", "open3d"}
    # nor are the layers of the other stages
    assert not loaded & {"pipeline.labelling", "pipeline.geometry", "pipeline.shards.build"}


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["no-such-command"]])
def test_without_a_known_command_every_layer_is_loaded(argv: list[str]) -> None:
    """The root help lists every command, and a typo gets click's message among them."""
    assert set(cli.COMMANDS.values()) <= _loaded(*argv)
