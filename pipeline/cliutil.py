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
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from pipeline.errors import ExitCode, IncompatibleError, PipelineError

if TYPE_CHECKING:
    from collections.abc import Callable

F = TypeVar("F", bound="Callable[..., Any]")

# Progress and messages go to stderr; stdout stays parseable.
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


#: without a terminal (dvc repro's log, CI), a progress line at most this often per task
LOG_EVERY_S = 10.0


class _LossColumn(ProgressColumn):
    """The task's ``loss`` field (training), blank for tasks without one."""

    def render(self, task: Any) -> Text:
        loss = task.fields.get("loss")
        return Text(f"loss {loss:.4g}" if isinstance(loss, float) else "")


class _Progress(Progress):
    """A rich progress bar that, when stderr is not a terminal, prints a plain line per
    task every :data:`LOG_EVERY_S` seconds and when it completes (rich itself shows
    nothing there until the end). A task's ``loss`` field, when set, is shown too."""

    def __init__(self, *args: Any, log: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._logged: dict[Any, float] = {}
        self._log = log

    def update(self, task_id: Any, *args: Any, **kwargs: Any) -> None:
        super().update(task_id, *args, **kwargs)
        self._maybe_log(task_id)

    def advance(self, task_id: Any, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._maybe_log(task_id)

    def _maybe_log(self, task_id: Any) -> None:
        if not self._log:
            return
        import time

        task = next((t for t in self.tasks if t.id == task_id), None)
        if task is None:
            return
        now = time.monotonic()
        done = task.total is not None and task.completed >= task.total
        if self._logged.get(task_id) == -1.0:
            return  # its completion was logged
        if not done and now - self._logged.get(task_id, now - LOG_EVERY_S) < LOG_EVERY_S:
            return
        self._logged[task_id] = -1.0 if done else now
        # a task counted as a fraction of 1 (simulate) reads better as a percentage
        done_txt = f"{task.completed:g}" if task.total != 1 else f"{100 * task.completed:.0f} %"
        of = f"/{task.total:g}" if task.total not in (None, 1) else ""
        loss = task.fields.get("loss")
        extra = f", loss {loss:.4g}" if isinstance(loss, float) else ""
        line = f"{task.description}: {done_txt}{of}{extra} ({task.elapsed or 0:.0f} s)"
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


def progress() -> Progress:
    """A rich progress bar on stderr (silent with DRIFT_NO_PROGRESS; plain lines every
    few seconds when stderr is not a terminal)."""
    quiet = bool(os.environ.get("DRIFT_NO_PROGRESS"))
    return _Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        _LossColumn(),
        console=err_console,
        transient=True,
        # without a terminal rich draws nothing useful (a blank line when it stops): the
        # plain lines of _Progress take over
        disable=quiet or not err_console.is_terminal,
        log=not quiet and not err_console.is_terminal,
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


def renamed_flag(new_value: Any, old_value: Any, old: str, new: str) -> Any:
    """The value of a flag that was renamed: ``new`` wins, ``old`` still works with a warning.

    Both flags given with different values is a usage error (exit 2).
    """
    if old_value is None:
        return new_value
    if new_value is not None and new_value != old_value:
        raise fail(f"{old} and {new} are the same flag ({old} is the old name); pass {new} only", 2)
    warn(f"{old} is now {new}; the old name still works but will go")
    return old_value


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
        except BrokenPipeError:
            # stdout's reader went away (`... | head`): not an error of ours. Point stdout at
            # devnull so that the interpreter's final flush does not fail again.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            raise typer.Exit(0) from None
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
    callback=_check_executor,
    help="local (this process, bag by bag) or ray (one Ray task per bag); "
    "default: params.yaml executor.backend.",
)
ADDRESS_OPTION: Any = typer.Option(
    None,
    "--address",
    help="With --executor ray: join this cluster (HOST:PORT from 'ray start --head', or "
    "auto); default: start a local cluster for this command and stop it afterwards.",
)
