"""Table definitions and their versions: the data contract of DESIGN §3.

This package is a leaf: it imports nothing of ours. Every Parquet table the
pipeline writes carries ``schema_version`` (and ``table``) in its key-value
metadata, and every reader checks it with :func:`check_version`.
"""

from __future__ import annotations

from schemas.tables import (
    TABLES,
    SchemaVersionError,
    TableSpec,
    check_version,
    schema_metadata,
    spec,
)

__all__ = [
    "TABLES",
    "SchemaVersionError",
    "TableSpec",
    "check_version",
    "schema_metadata",
    "spec",
]
