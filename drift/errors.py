"""The errors ``drift`` reports: the project's one error family (``pipeline.errors``).

``drift`` shares the exit codes of ``drift-data`` so scripts see one contract; only this
leaf module of ``pipeline`` (and its CLI helpers) is imported, never its bag I/O.
"""

from __future__ import annotations

from pipeline.errors import (
    BagFormatError,
    IncompatibleError,
    InputNotFoundError,
    MissingDataError,
    PipelineError,
)


class DataNotFoundError(InputNotFoundError):
    """A shards directory, split, checkpoint or sample that does not exist (exit 3)."""


class DataError(MissingDataError):
    """Content that is absent or unusable: empty split, bad stats, unknown id (exit 6)."""


class CheckpointError(IncompatibleError):
    """A checkpoint this release cannot load (exit 7)."""


class CorruptCheckpointError(BagFormatError):
    """A checkpoint file that is empty, truncated or not a torch file (exit 4)."""


__all__ = [
    "CheckpointError",
    "CorruptCheckpointError",
    "DataError",
    "DataNotFoundError",
    "PipelineError",
]
