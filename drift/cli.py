"""The ``drift`` command line: train, evaluate, plan and report."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="drift",
    help="Train and evaluate DRIFT, its baselines and ablations on a shards directory.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def main() -> None:
    app()
