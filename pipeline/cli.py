"""The ``drift-data`` command line: one sub-command per pipeline stage."""

from __future__ import annotations

import typer

from pipeline.cliutil import version_option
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


@app.callback(invoke_without_command=True)
def _root(
    ctx: typer.Context,
    version: bool = version_option(),
) -> None:
    if ctx.invoked_subcommand is None:  # no command: the help, with the usage code
        typer.echo(ctx.get_help())
        raise typer.Exit(2)


def main() -> None:
    app()
