"""Reading and writing ``register/<bag_id>/poses.parquet`` (schema ``poses``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.atomic import write_table
from pipeline.errors import InputNotFoundError
from pipeline.geometry.transforms import se3
from schemas import check_version, schema_metadata, spec

POSES_FILE = "poses.parquet"
_POSE_COLS = ("x", "y", "z", "qx", "qy", "qz", "qw")

# Values of the ``source`` column.
SOURCE_ICP = "icp"  # ICP refinement accepted
SOURCE_ODOM = "odom"  # odometry increment (ICP off, first scan, or ICP rejected)
SOURCE_GAP = "gap"  # odometry missing or gappy around the stamp: do not trust
SOURCE_EMPTY = "empty"  # the scan has no points


@dataclass(frozen=True)
class PoseTrack:
    """One pose per scan (base_link in odom), as read from ``poses.parquet``.

    Attributes:
        scan_index: (N,) int32 row of the scan in ``scans.parquet``.
        stamp_ns: (N,) int64 scan stamps.
        position: (N, 3) refined positions (NaN where unknown).
        quat: (N, 4) refined orientations (NaN where unknown).
        odom_position: (N, 3) odometry-only positions.
        odom_quat: (N, 4) odometry-only orientations.
        icp_fitness: (N,) float32 (NaN where ICP did not run).
        icp_rmse: (N,) float32 (NaN where ICP did not run).
        source: (N,) str, one of ``icp``, ``odom``, ``gap``, ``empty``.
    """

    scan_index: np.ndarray
    stamp_ns: np.ndarray
    position: np.ndarray
    quat: np.ndarray
    odom_position: np.ndarray
    odom_quat: np.ndarray
    icp_fitness: np.ndarray
    icp_rmse: np.ndarray
    source: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    @property
    def usable(self) -> np.ndarray:
        """(N,) rows whose refined pose can be used (not a gap, not empty, finite)."""
        finite = np.isfinite(self.position).all(axis=1) & np.isfinite(self.quat).all(axis=1)
        return np.asarray(finite & np.isin(self.source, [SOURCE_ICP, SOURCE_ODOM]))

    def matrices(self) -> np.ndarray:
        """(N, 4, 4) T_odom_base of the refined poses (NaN rows where unknown)."""
        return se3(self.position, self.quat)


def write_poses(path: Path, track: PoseTrack) -> None:
    """Write a pose track atomically with the ``poses`` schema."""
    sch = spec("poses").schema
    cols: dict[str, pa.Array] = {
        "scan_index": pa.array(track.scan_index, pa.int32()),
        "stamp_ns": pa.array(track.stamp_ns, pa.int64()),
    }
    for prefix, pos, q in (
        ("", track.position, track.quat),
        ("odom_", track.odom_position, track.odom_quat),
    ):
        values = np.concatenate([pos, q], axis=1)
        for j, name in enumerate(_POSE_COLS):
            v = values[:, j]
            cols[prefix + name] = pa.array(v, pa.float64(), mask=~np.isfinite(v))
    for name in ("icp_fitness", "icp_rmse"):
        v = np.asarray(getattr(track, name), dtype=np.float32)
        cols[name] = pa.array(v, pa.float32(), mask=~np.isfinite(v))
    cols["source"] = pa.array(track.source.tolist(), pa.string())
    table = pa.table(
        [cols[f.name] for f in sch], schema=sch.with_metadata(schema_metadata("poses"))
    )
    write_table(path, table)


def read_poses(path: Path) -> PoseTrack:
    """Read ``poses.parquet`` (a file, or a ``register/<bag_id>`` folder holding one).

    Raises:
        InputNotFoundError: the file does not exist.
        SchemaVersionError: the file was written by an incompatible version.
    """
    path = Path(path)
    if path.is_dir():
        path = path / POSES_FILE
    if not path.is_file():
        raise InputNotFoundError(f"{path}: no registered poses; run 'drift-data register' first")
    pf = pq.ParquetFile(path)
    check_version("poses", pf.schema_arrow.metadata, str(path))
    t = pf.read()

    def num(name: str, dtype: type = np.float64) -> np.ndarray:
        return np.asarray(t.column(name).to_numpy(zero_copy_only=False), dtype=dtype)

    def block(prefix: str, names: tuple[str, ...]) -> np.ndarray:
        return np.stack([num(prefix + n) for n in names], axis=1)

    return PoseTrack(
        scan_index=num("scan_index", np.int32),
        stamp_ns=num("stamp_ns", np.int64),
        position=block("", _POSE_COLS[:3]),
        quat=block("", _POSE_COLS[3:]),
        odom_position=block("odom_", _POSE_COLS[:3]),
        odom_quat=block("odom_", _POSE_COLS[3:]),
        icp_fitness=num("icp_fitness", np.float32),
        icp_rmse=num("icp_rmse", np.float32),
        source=np.asarray(t.column("source").to_pylist(), dtype=object),
    )
