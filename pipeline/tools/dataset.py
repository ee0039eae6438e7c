"""Finding and reading a dataset folder for the dataset tools.

The layout and meta formats belong to :mod:`pipeline.shards` (``layout``, ``info``);
this module adds what the tools need on top: errors that name the dataset, reading a
split whatever its info.json says (``validate`` must see files info.json forgot),
and column helpers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.errors import BagFormatError, InputNotFoundError, MissingDataError
from pipeline.shards.layout import CHALLENGE, INFO_PATH, REBUILD, SHARD_GLOB, SPLITS, STATS_PATH
from schemas import check_version

if TYPE_CHECKING:
    from collections.abc import Sequence

SAMPLES = "samples"
# The record of a mined subset, beside its shards (``challenge/info.json``).
SUBSET_RECORD = "info.json"
# Where a samples table may carry the anchor's map pose (needed for the split check);
# the samples schema does not hold them yet, so they are optional extra columns.
ANCHOR_COLUMNS: tuple[str, ...] = ("anchor_x", "anchor_y", "anchor_yaw")

__all__ = [
    "ANCHOR_COLUMNS",
    "CHALLENGE",
    "INFO_PATH",
    "REBUILD",
    "SAMPLES",
    "SHARD_GLOB",
    "SPLITS",
    "STATS_PATH",
    "SUBSET_RECORD",
]


def require_dataset(root: Path) -> Path:
    """``root`` if it is a folder, else a clear error."""
    root = Path(root)
    if not root.is_dir():
        raise InputNotFoundError(
            f"{root}: dataset folder not found; build it with '{REBUILD}' or pass its path"
        )
    return root


def read_json(path: Path) -> dict[str, Any]:
    """Read one JSON object with errors that name the file."""
    if not path.is_file():
        raise InputNotFoundError(f"{path}: missing; rebuild the dataset with '{REBUILD}'")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise BagFormatError(f"{path}: not valid JSON ({err}); rebuild with '{REBUILD}'") from err
    if not isinstance(data, dict):
        raise BagFormatError(f"{path}: expected a JSON object; rebuild with '{REBUILD}'")
    return data


def split_files(root: Path, split: str) -> list[Path]:
    """The shard files of ``split`` on disk, in order (empty when it has none)."""
    return sorted((Path(root) / split).glob(SHARD_GLOB))


def require_split(root: Path, split: str) -> list[Path]:
    """The shards of ``split``, or an error that lists the splits present."""
    files = split_files(root, split)
    if not files:
        present = [s for s in SPLITS if split_files(root, s)]
        raise MissingDataError(
            f"{Path(root) / split}: no {SHARD_GLOB} shards; splits with shards: "
            f"{', '.join(present) or 'none'} (pass --split)"
        )
    return files


def check_shard(path: Path) -> str:
    """Check the samples schema version in a shard's metadata; return the version."""
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as err:
        raise BagFormatError(f"{path}: not a readable Parquet file ({err})") from err
    return check_version(SAMPLES, schema.metadata, str(path))


def read_split(root: Path, split: str, columns: Sequence[str]) -> pa.Table:
    """Some columns of every row of ``split`` (versions checked)."""
    tables = []
    for f in split_files(root, split):
        check_shard(f)
        tables.append(pq.read_table(f, columns=list(columns)))
    return pa.concat_tables(tables)


def fixed_column(table: pa.Table, name: str, width: int) -> np.ndarray:
    """A fixed-size list column as ``(rows, width)`` float64, NaN rows where null."""
    col = table.column(name).combine_chunks()
    out = np.full((len(col), width), np.nan)
    valid = col.is_valid().to_numpy(zero_copy_only=False)
    if valid.any():
        flat = pc.list_flatten(col.filter(pa.array(valid))).to_numpy(zero_copy_only=False)
        out[valid] = np.asarray(flat, dtype=np.float64).reshape(-1, width)
    return out


def float_column(table: pa.Table, name: str) -> np.ndarray:
    """A nullable scalar column as float64 with NaN for null."""
    col = table.column(name).combine_chunks()
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)
