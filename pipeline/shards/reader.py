"""Reading a shards directory: its meta files and its rows as numpy arrays."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.errors import InputNotFoundError
from pipeline.shards.info import DatasetInfo, FeatureStats, load_stats
from pipeline.shards.layout import INFO_PATH, REBUILD, STATS_PATH
from schemas import check_version

if TYPE_CHECKING:
    from collections.abc import Iterator

    import pyarrow as pa

# fixed-size columns and their per-row shapes
_FIXED: dict[str, tuple[int, ...]] = {
    "vel_hist": (10, 2),
    "goal_far": (2,),
    "goal_local": (2,),
    "traj_gt": (16, 2),
    "traj_expert": (16, 2),
    "expert_dt": (16,),
}


class ShardReader:
    """Read-only access to ``dataset/`` (meta/info.json, meta/stats.json, shards)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        if not (self.root / INFO_PATH).is_file():
            raise InputNotFoundError(
                f"{self.root}: not a shards directory (no {INFO_PATH}); build it with '{REBUILD}'"
            )
        self.info = DatasetInfo.load(self.root / INFO_PATH)

    def stats(self) -> dict[str, FeatureStats]:
        return load_stats(self.root / STATS_PATH)

    def files(self, split: str) -> list[Path]:
        return [self.root / rel for rel in self.info.shards.get(split, [])]

    def iter_tables(self, split: str, columns: list[str] | None = None) -> Iterator[pa.Table]:
        """Each shard of ``split`` as a table, after checking its schema version."""
        for path in self.files(split):
            pf = pq.ParquetFile(path)
            check_version("samples", pf.schema_arrow.metadata, str(path))
            yield pf.read(columns=columns)

    def read(self, split: str, columns: list[str] | None = None) -> dict[str, Any]:
        """All rows of ``split`` as arrays (see :func:`table_arrays`)."""
        import pyarrow as pa

        tables = list(self.iter_tables(split, columns))
        if not tables:
            from schemas import spec

            sch = spec("samples").schema
            empty = sch if columns is None else pa.schema([sch.field(c) for c in columns])
            return table_arrays(empty.empty_table())
        return table_arrays(pa.concat_tables(tables))


def table_arrays(table: pa.Table) -> dict[str, Any]:
    """Columns of a samples table as numpy, without a Python loop per element.

    Fixed-size lists become (rows, *shape) arrays (NaN rows where null); ``lidar_xyz``
    and ``lidar_frame`` become lists of per-row arrays ((N_i, 3) and (N_i,)) built by
    splitting the flat values at the row offsets.
    """
    out: dict[str, Any] = {}
    n = table.num_rows
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if name in _FIXED:
            shape = _FIXED[name]
            width = int(np.prod(shape))
            valid = ~np.asarray(col.is_null().to_numpy(zero_copy_only=False), dtype=bool)
            flat = np.asarray(pc.list_flatten(col).to_numpy(zero_copy_only=False), dtype=np.float32)
            arr = np.full((n, width), np.nan, dtype=np.float32)
            arr[valid] = flat.reshape(-1, width)
            out[name] = arr.reshape(n, *shape)
        elif name in ("lidar_xyz", "lidar_frame"):
            offsets = np.asarray(col.offsets.to_numpy(), dtype=np.int64)
            base = offsets[0]
            values = np.asarray(col.values.to_numpy(zero_copy_only=False))[base : offsets[-1]]
            cuts = offsets[1:-1] - base
            if name == "lidar_xyz":
                out[name] = [a.reshape(-1, 3) for a in np.split(values.astype(np.float32), cuts)]
            else:
                out[name] = np.split(values.astype(np.uint8), cuts)
        else:
            out[name] = np.asarray(col.to_numpy(zero_copy_only=False))
    return out
