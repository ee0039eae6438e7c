"""The ``drift-data`` command line: one sub-command per pipeline stage."""

from __future__ import annotations

import typer

from pipeline import __version__
from pipeline.geometry import commands as geometry_commands
from pipeline.grids import commands as grid_commands
from pipeline.io import commands as io_commands
from pipeline.labelling import commands as label_commands
from pipeline.mining import commands as mining_commands
from pipeline.shards import commands as shard_commands
from pipeline.sim import commands as sim_commands
from pipeline.tools import commands as tool_commands

app = typer.Typer(
    name="drift-data",
    help="Robot logs (ROS1 .bag, ROS2 .db3/.mcap, standalone .mcap) to labelled DRIFT shards.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for module in (
    sim_commands,
    io_commands,
    geometry_commands,
    grid_commands,
    label_commands,
    shard_commands,
    mining_commands,
    tool_commands,
):
    module.register(app)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", help="Print the version and exit."),
) -> None:
    if version:
        typer.echo(__version__)
        raise typer.Exit(0)


def main() -> None:
    app()
