"""The one error family of ``drift-data`` and its documented exit codes.

Library code raises these; only the CLI turns them into a one-line message on
stderr and an exit code. A message names the file, says what is wrong and says
what to do.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Exit codes of every ``drift-data`` command (also listed in the README)."""

    OK = 0
    USAGE = 2  # bad flags or arguments (typer's own code)
    NOT_FOUND = 3  # a path does not exist
    BAD_FORMAT = 4  # not a bag, zero-byte, truncated, unknown serialization
    MISSING_TYPES = 5  # message definitions missing
    MISSING_DATA = 6  # a needed topic/table/content is absent (no PointCloud2, no motion, ...)
    INCOMPATIBLE = 7  # a table written by an incompatible schema version
    INVALID = 8  # `validate` found problems
    EXECUTOR = 9  # a Ray task's worker died, or the cluster cannot be started or joined


class PipelineError(Exception):
    """Base of every error ``drift-data`` reports to the user."""

    code: ExitCode = ExitCode.MISSING_DATA


class InputNotFoundError(PipelineError):
    code = ExitCode.NOT_FOUND


class BagFormatError(PipelineError):
    code = ExitCode.BAD_FORMAT


class MissingTypesError(PipelineError):
    code = ExitCode.MISSING_TYPES


class MissingDataError(PipelineError):
    code = ExitCode.MISSING_DATA


class IncompatibleError(PipelineError):
    code = ExitCode.INCOMPATIBLE


class ValidationError(PipelineError):
    code = ExitCode.INVALID


class ExecutorError(PipelineError):
    """A bag's task failed on the Ray executor (the bag's own error keeps its own code)."""

    code = ExitCode.EXECUTOR


class UsageError(PipelineError):
    """Flags or arguments that cannot work together, or a path of the wrong kind."""

    code = ExitCode.USAGE


class ParamsError(UsageError):
    """params.yaml names a key no stage reads, or gives a value of the wrong type."""
