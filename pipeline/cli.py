"""The ``drift-data`` command line: one sub-command per pipeline stage.

Each layer's ``commands`` module registers its commands. ``main`` imports only the module
of the command it was asked for (``COMMANDS``), so ``drift-data extract`` does not load
scipy, numba and polars for the stages it does not run; without a known command name
(``--help``, ``--version``, a typo) every module is loaded, so the help lists them all
and a wrong name gets click's own message. ``app`` (every command) is built on first use.
"""

from __future__ import annotations

import functools
import importlib
import sys
from typing import TYPE_CHECKING

import typer

from pipeline.cliutil import version_option

if TYPE_CHECKING:
    from collections.abc import Sequence

# command -> the module whose register(app) adds it (tests/pipeline/test_cli_lazy.py
# checks this table against what the modules register)
COMMANDS: dict[str, str] = {
    "simulate": "pipeline.sim.commands",
    "extract": "pipeline.io.commands",
    "register": "pipeline.geometry.commands",
    "map": "pipeline.grids.commands",
    "label": "pipeline.labelling.commands",
    "shard": "pipeline.shards.commands",
    "filter-challenge": "pipeline.mining.commands",
    "validate": "pipeline.tools.commands",
    "inspect": "pipeline.tools.commands",
    "stats": "pipeline.tools.commands",
    "show": "pipeline.tools.commands",
}
HELP = "Robot logs (ROS1 .bag, ROS2 .db3/.mcap, standalone .mcap) to labelled DRIFT shards."


def _root(
    ctx: typer.Context,
    version: bool = version_option(),
) -> None:
    if ctx.invoked_subcommand is None:  # no command: the help, with the usage code
        typer.echo(ctx.get_help())
        raise typer.Exit(2)


def build_app(modules: Sequence[str] | None = None) -> typer.Typer:
    """A ``drift-data`` app with the commands of ``modules`` (None: every module)."""
    names = list(dict.fromkeys(COMMANDS.values())) if modules is None else list(modules)
    cli = typer.Typer(
        name="drift-data",
        help=HELP,
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )
    for name in names:
        importlib.import_module(name).register(cli)
    cli.callback(invoke_without_command=True)(_root)
    return cli


def _command(argv: Sequence[str]) -> str | None:
    """The sub-command named on the command line (the root takes flags only)."""
    return next((a for a in argv if not a.startswith("-")), None)


@functools.cache
def _every_command() -> typer.Typer:
    return build_app()


def __getattr__(name: str) -> typer.Typer:
    """``pipeline.cli.app``: every command, built on first use."""
    if name != "app":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return _every_command()


def main() -> None:
    module = COMMANDS.get(_command(sys.argv[1:]) or "")
    build_app(None if module is None else [module])()
