"""Motion compensation of a spinning LiDAR sweep with the odometry during the sweep."""

from __future__ import annotations

import numpy as np

from pipeline.geometry.transforms import interpolate_poses, se3, se3_inverse


class Deskewer:
    """Moves every point of a sweep into the sensor frame at the scan stamp.

    A point measured ``t_offset`` seconds after the stamp was seen from the pose
    the sensor had then; odometry (smooth over one sweep even when it drifts)
    gives that motion. The sweep is cut into ``bins`` time slices, one transform
    per slice, so the cost is a few matrix products per scan.
    """

    def __init__(self, odom: dict[str, np.ndarray], bins: int) -> None:
        self._stamps = np.asarray(odom["stamp_ns"], dtype=np.int64)
        self._pos = np.stack([odom["x"], odom["y"], odom["z"]], axis=1)
        self._quat = np.stack([odom["qx"], odom["qy"], odom["qz"], odom["qw"]], axis=1)
        self.bins = max(int(bins), 1)

    def apply(
        self, xyz: np.ndarray, t_offset: np.ndarray | None, stamp_ns: int, t_base_lidar: np.ndarray
    ) -> np.ndarray:
        """Deskewed (N, 3) float32 points; unchanged when there is no timing or no motion info."""
        if t_offset is None or xyz.shape[0] == 0 or t_offset.shape[0] != xyz.shape[0]:
            return xyz
        t = np.nan_to_num(np.asarray(t_offset, dtype=np.float64))
        t_max = float(t.max())
        if t_max <= 0 and float(t.min()) >= 0:
            return xyz
        t_min = min(float(t.min()), 0.0)
        edges = np.linspace(t_min, t_max, self.bins + 1)
        centres = np.concatenate([[0.0], 0.5 * (edges[:-1] + edges[1:])])
        query = stamp_ns + np.round(centres * 1e9).astype(np.int64)
        poses = interpolate_poses(self._stamps, self._pos, self._quat, query)
        if not poses.inside.all():
            return xyz
        t_odom_lidar = se3(poses.position, poses.quat) @ t_base_lidar
        rel = se3_inverse(t_odom_lidar[0]) @ t_odom_lidar[1:]  # (bins, 4, 4)
        idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, self.bins - 1)
        rot = rel[idx, :3, :3]
        out: np.ndarray = np.einsum("nij,nj->ni", rot, xyz.astype(np.float64)) + rel[idx, :3, 3]
        return out.astype(np.float32)
