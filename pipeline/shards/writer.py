"""Size-capped shard files of one split (``{split}/part-NNNNN.parquet``)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.atomic import PARQUET_COMPRESSION, atomic_path
from pipeline.shards.layout import ROW_GROUP_ROWS, shard_path
from schemas import schema_metadata, spec


class ShardWriter:
    """Buffers sample rows of one split and writes a shard each time the cap is reached.

    The cap applies to the uncompressed Arrow size of a shard's rows, so a zstd
    file always stays below it. Each file is written atomically (temp + rename).
    """

    def __init__(self, root: Path, split: str, max_bytes: int) -> None:
        self.root = Path(root)
        self.split = split
        self.max_bytes = int(max_bytes)
        self.schema = spec("samples").schema.with_metadata(schema_metadata("samples"))
        self._buffer: list[pa.Table] = []
        self._buffered = 0
        self.files: list[str] = []
        self.rows = 0
        self.bytes = 0

    def add(self, table: pa.Table) -> None:
        """Queue rows (a table with the ``samples`` schema)."""
        if table.num_rows == 0:
            return
        self._buffer.append(table)
        self._buffered += table.nbytes
        while self._buffered >= self.max_bytes:
            self._flush(partial=True)

    def _flush(self, partial: bool) -> None:
        table = pa.concat_tables(self._buffer) if self._buffer else None
        self._buffer, self._buffered = [], 0
        if table is None or table.num_rows == 0:
            return
        if partial:
            # take whole rows up to the cap; the rest stays buffered
            per_row = max(table.nbytes / table.num_rows, 1.0)
            n = max(1, min(table.num_rows, int(self.max_bytes // per_row)))
            head, rest = table.slice(0, n), table.slice(n)
            if rest.num_rows:
                self._buffer, self._buffered = [rest], rest.nbytes
            table = head
        self._write(table)

    def _write(self, table: pa.Table) -> None:
        rel = shard_path(self.split, len(self.files))
        target = self.root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        table = table.cast(self.schema)
        with atomic_path(target) as tmp:
            pq.write_table(
                table, tmp, compression=PARQUET_COMPRESSION, row_group_size=ROW_GROUP_ROWS
            )
        self.files.append(rel)
        self.rows += table.num_rows
        self.bytes += target.stat().st_size

    def close(self) -> None:
        """Write what is buffered."""
        self._flush(partial=False)
