"""Reading an extract folder (``extract/<bag_id>/``): the contract of DESIGN §3.

Every later stage reads extraction output through this module only.
Layout: ``manifest.json``, ``scans.parquet``, ``odom.parquet`` (absent when the
log has no motion source), ``tf_static.json``.

``tf_static.json`` is a list of transforms
``{"parent": str, "child": str, "translation": [x, y, z], "rotation": [qx, qy, qz, qw]}``
with frame ids normalized (no leading ``/``). Extraction also writes an informational
``"source"`` key per transform (``/tf_static``, or ``/tf (constant)`` for a /tf edge
that never moves); readers ignore it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.errors import InputNotFoundError, MissingDataError
from schemas import check_version

if TYPE_CHECKING:
    from collections.abc import Iterator

MANIFEST = "manifest.json"
SCANS = "scans.parquet"
ODOM = "odom.parquet"
#: the odometry `drift-data register --odometry lidar` writes into its bag folder
LIDAR_ODOM = "lidar_odom.parquet"
TF_STATIC = "tf_static.json"


@dataclass(frozen=True)
class Scan:
    """One LiDAR scan: points (N, 3) float32 in the sensor frame ``frame_id``."""

    index: int
    stamp_ns: int
    frame_id: str
    xyz: np.ndarray
    # (N,) float32 seconds of each point after stamp_ns; only with iter_scans(with_time=True)
    t_offset: np.ndarray | None = None


@dataclass(frozen=True)
class StaticTransform:
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # qx, qy, qz, qw


def list_column(table: Any, name: str, dtype: type = np.float32) -> np.ndarray:
    """The flat values of a list column as numpy, without a Python loop per element."""
    col = table.column(name)
    # a Table gives a ChunkedArray, a RecordBatch (iter_batches) a plain Array
    if hasattr(col, "combine_chunks"):
        col = col.combine_chunks()
    return np.asarray(pc.list_flatten(col).to_numpy(zero_copy_only=False), dtype=dtype)


class ExtractFolder:
    """Read access to one bag's extraction output."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        #: the odometry table read by :meth:`odom` (the extract's own, unless
        #: :meth:`with_lidar_odometry` points it at register's LiDAR odometry)
        self.odom_path = self.path / ODOM
        if not (self.path / MANIFEST).is_file():
            raise InputNotFoundError(
                f"{self.path}: not an extract folder (no {MANIFEST}); "
                "run 'drift-data extract BAG --out DIR' first"
            )

    @property
    def bag_id(self) -> str:
        return self.path.name

    @cached_property
    def manifest(self) -> dict[str, Any]:
        data: dict[str, Any] = json.loads((self.path / MANIFEST).read_text())
        return data

    @property
    def has_odometry(self) -> bool:
        return self.odom_path.is_file()

    def with_lidar_odometry(self, register_dir: Path) -> ExtractFolder:
        """This folder reading ``register_dir``'s LiDAR odometry (``register --odometry
        lidar``) as its odometry, when register wrote one; else this folder itself."""
        lidar = Path(register_dir) / LIDAR_ODOM
        if not lidar.is_file():
            return self
        view = ExtractFolder(self.path)
        view.odom_path = lidar
        return view

    def require_odometry(self) -> None:
        if not self.has_odometry:
            raise MissingDataError(
                f"{self.path}: no motion source (no {ODOM}); the log has neither "
                "nav_msgs/Odometry nor TF odom->base_link. Re-extract with "
                "'--odom-topic TOPIC' or use a log that records odometry"
            )

    def scans_table(self, columns: list[str] | None = None) -> Any:
        path = self.path / SCANS
        if not path.is_file():
            raise MissingDataError(f"{self.path}: no {SCANS}; re-run 'drift-data extract --force'")
        pf = pq.ParquetFile(path)
        check_version("scans", pf.schema_arrow.metadata, str(path))
        return pf.read(columns=columns)

    @cached_property
    def scan_stamps(self) -> np.ndarray:
        t = self.scans_table(columns=["stamp_ns", "n_points"])
        return np.asarray(t.column("stamp_ns").to_numpy(), dtype=np.int64)

    @cached_property
    def scan_n_points(self) -> np.ndarray:
        t = self.scans_table(columns=["n_points"])
        return np.asarray(t.column("n_points").to_numpy(), dtype=np.int64)

    def iter_scans(self, batch_rows: int = 64, with_time: bool = False) -> Iterator[Scan]:
        """Stream scans in file order (memory bounded by ``batch_rows``).

        With ``with_time`` each scan also carries its per-point ``t_offset``
        (None for scans that recorded none).
        """
        path = self.path / SCANS
        pf = pq.ParquetFile(path)
        check_version("scans", pf.schema_arrow.metadata, str(path))
        index = 0
        cols = ["stamp_ns", "frame_id", "n_points", "x", "y", "z"]
        if with_time:
            cols.append("t_offset")
        for batch in _batches(pf, cols, batch_rows):
            n = np.asarray(batch.column("n_points").to_numpy(), dtype=np.int64)
            offsets = np.concatenate([[0], np.cumsum(n)])
            xyz = np.stack([list_column(batch, c) for c in ("x", "y", "z")], axis=1)
            stamps = batch.column("stamp_ns").to_numpy()
            frames = batch.column("frame_id").to_pylist()
            times: list[np.ndarray | None] = [None] * batch.num_rows
            if with_time:
                tcol = batch.column("t_offset")
                valid = np.asarray(tcol.is_valid().to_numpy(zero_copy_only=False), dtype=bool)
                lens = np.where(valid, n, 0)
                t_off = np.concatenate([[0], np.cumsum(lens)])
                flat = list_column(batch, "t_offset")
                times = [
                    flat[t_off[i] : t_off[i + 1]] if valid[i] else None
                    for i in range(batch.num_rows)
                ]
            for i in range(batch.num_rows):
                yield Scan(
                    index=index,
                    stamp_ns=int(stamps[i]),
                    frame_id=str(frames[i] or ""),
                    xyz=xyz[offsets[i] : offsets[i + 1]],
                    t_offset=times[i],
                )
                index += 1

    def odom(self) -> dict[str, np.ndarray]:
        """Odometry columns as numpy arrays, sorted by stamp."""
        self.require_odometry()
        path = self.odom_path
        pf = pq.ParquetFile(path)
        check_version("odom", pf.schema_arrow.metadata, str(path))
        t = pf.read()
        order = np.argsort(t.column("stamp_ns").to_numpy(), kind="stable")
        out: dict[str, np.ndarray] = {}
        for name in ("stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "wz"):
            out[name] = np.asarray(t.column(name).to_numpy(zero_copy_only=False))[order]
        return out

    def tf_static(self) -> list[StaticTransform]:
        path = self.path / TF_STATIC
        if not path.is_file():
            return []
        items = json.loads(path.read_text())
        return [
            StaticTransform(
                parent=str(d["parent"]).lstrip("/"),
                child=str(d["child"]).lstrip("/"),
                translation=tuple(float(v) for v in d["translation"]),  # type: ignore[arg-type]
                rotation=tuple(float(v) for v in d["rotation"]),  # type: ignore[arg-type]
            )
            for d in items
        ]


def _batches(pf: pq.ParquetFile, columns: list[str], batch_rows: int) -> Iterator[Any]:
    """Record batches, one row group at a time.

    ``ParquetFile.iter_batches`` keeps memory growing with the file (measured:
    590 MB resident after one pass over a 1800-scan file); reading row group by
    row group stays flat (160 MB).
    """
    for group in range(pf.num_row_groups):
        yield from pf.read_row_group(group, columns=columns).to_batches(max_chunksize=batch_rows)


def extract_folders(root: Path) -> list[ExtractFolder]:
    """All extract folders under ``root`` (sorted by bag_id)."""
    root = Path(root)
    if (root / MANIFEST).is_file():
        return [ExtractFolder(root)]
    if root.is_file():
        hint = root.parent if (root.parent / MANIFEST).is_file() else "an extract/ root"
        raise InputNotFoundError(
            f"{root}: is a file, not an extract folder; pass the folder ({hint})"
        )
    if not root.is_dir():
        raise InputNotFoundError(f"{root}: no such folder; run 'drift-data extract' first")
    found = [ExtractFolder(p) for p in sorted(root.iterdir()) if (p / MANIFEST).is_file()]
    if not found:
        raise MissingDataError(
            f"{root}: holds no extract folders; run 'drift-data extract BAG --out {root}'"
        )
    return found
