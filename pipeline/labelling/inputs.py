"""The registered poses as labelling and sharding use them (read by ``pipeline.geometry.poses``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import MissingDataError
from pipeline.geometry.poses import POSES_FILE, read_poses
from pipeline.geometry.transforms import yaw_of

POSES = POSES_FILE


@dataclass(frozen=True)
class Poses:
    """Refined base_link poses in odom per scan, and which of them can be trusted.

    Attributes:
        row_of_scan: (N_scans,) row per scan index, -1 where the scan has no pose row.
        stamp_ns: (M,) int64 pose stamps.
        xyz: (M, 3) positions.
        quat: (M, 4) orientations.
        yaw: (M,) headings.
        usable: (M,) the pose is finite and from ICP or odometry (not ``gap``/``empty``).
    """

    row_of_scan: np.ndarray
    stamp_ns: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    yaw: np.ndarray
    usable: np.ndarray

    def track(self) -> tuple[np.ndarray, np.ndarray]:
        """Stamp-sorted (T,) stamps and (T, 3) positions of the usable poses only."""
        rows = np.flatnonzero(self.usable)
        rows = rows[np.argsort(self.stamp_ns[rows], kind="stable")]
        return self.stamp_ns[rows], self.xyz[rows]

    def track_rows(self) -> np.ndarray:
        """Row of each usable pose in :meth:`track` order."""
        rows = np.flatnonzero(self.usable)
        return rows[np.argsort(self.stamp_ns[rows], kind="stable")]


def load_poses(register_dir: Path, n_scans: int) -> Poses:
    """Read ``register_dir/poses.parquet`` and index it by scan.

    Raises:
        InputNotFoundError: no poses file.
        MissingDataError: no usable pose at all.
    """
    t = read_poses(Path(register_dir))
    row_of_scan = np.full(max(int(n_scans), 1), -1, dtype=np.int64)
    idx = np.asarray(t.scan_index, dtype=np.int64)
    inside = (idx >= 0) & (idx < len(row_of_scan))
    row_of_scan[idx[inside]] = np.flatnonzero(inside)
    usable = np.asarray(t.usable, dtype=bool)
    if not usable.any():
        raise MissingDataError(
            f"{Path(register_dir) / POSES}: no usable pose (all gap or empty); check the "
            "odometry of this bag and re-run 'drift-data register --force'"
        )
    yaw = np.where(usable, yaw_of(np.where(usable[:, None], t.quat, [0.0, 0.0, 0.0, 1.0])), np.nan)
    return Poses(
        row_of_scan=row_of_scan[: int(n_scans)],
        stamp_ns=np.asarray(t.stamp_ns, dtype=np.int64),
        xyz=np.asarray(t.position, dtype=np.float64),
        quat=np.asarray(t.quat, dtype=np.float64),
        yaw=np.asarray(yaw, dtype=np.float64),
        usable=usable,
    )
