"""What every ``drift-data`` command shares: stderr console, progress, error handling."""

from __future__ import annotations

import functools
import os
import sys
from typing import TYPE_CHECKING, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from pipeline.errors import ExitCode, IncompatibleError, PipelineError

if TYPE_CHECKING:
    from collections.abc import Callable

F = TypeVar("F", bound="Callable[..., Any]")

# Progress and messages go to stderr; stdout stays parseable.
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def progress() -> Progress:
    """A rich progress bar on stderr (silent when stderr is not a terminal and CI is set)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
        disable=bool(os.environ.get("DRIFT_NO_PROGRESS")),
    )


def warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/] {message}")


def info(message: str) -> None:
    err_console.print(message)


def fail(message: str, code: int) -> typer.Exit:
    """Print one line on stderr and return the Exit to raise."""
    # plain write: one line, never wrapped by rich
    sys.stderr.write(f"error: {message}\n")
    sys.stderr.flush()
    return typer.Exit(code)


def handle_errors(func: F) -> F:
    """Turn PipelineError (and schema version errors) into one stderr line + exit code."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from schemas import SchemaVersionError

        try:
            return func(*args, **kwargs)
        except PipelineError as err:
            raise fail(str(err), int(err.code)) from None
        except SchemaVersionError as err:
            raise fail(str(err), int(IncompatibleError.code)) from None
        except KeyboardInterrupt:
            raise fail("interrupted; re-run the same command to resume", 130) from None
        except (typer.Exit, typer.Abort):
            raise
        except Exception as err:
            if os.environ.get("DRIFT_DEBUG"):
                raise
            raise fail(
                f"internal error {type(err).__name__}: {err} "
                "(a bug: re-run with DRIFT_DEBUG=1 for the traceback and report it)",
                1,
            ) from None

    return wrapper  # type: ignore[return-value]


__all__ = ["ExitCode", "err_console", "fail", "handle_errors", "info", "progress", "warn"]


def _print_version(value: bool) -> None:
    if value:
        from pipeline import __version__

        typer.echo(__version__)
        raise typer.Exit(0)


def version_option() -> Any:
    """The ``--version`` option of both CLIs: prints the package version, exits 0."""
    return typer.Option(
        False,
        "--version",
        help="Print the version and exit.",
        is_eager=True,
        callback=_print_version,
    )


def _check_executor(value: str | None) -> str | None:
    if value is not None and value not in ("local", "ray"):
        raise typer.BadParameter(f"{value!r}: expected local or ray")
    return value


# --executor/--address of every per-bag stage (pipeline.executor)
EXECUTOR_OPTION: Any = typer.Option(
    None,
    "--executor",
    callback=lambda value: _check_executor(value),
    help="local (this process, bag by bag) or ray (one Ray task per bag); "
    "default: params.yaml executor.backend.",
)
ADDRESS_OPTION: Any = typer.Option(
    None,
    "--address",
    help="With --executor ray: join this cluster (HOST:PORT from 'ray start --head', or "
    "auto); default: start a local cluster for this command and stop it afterwards.",
)
