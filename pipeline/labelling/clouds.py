"""The sample's LiDAR: the last scans in the anchor's local frame, cropped and voxelized.

The label stage (which plans labels clear of these clouds' obstacles) and the shard
stage (which writes them as ``lidar_xyz``) build them with the same code, so both see
the same points.

Each scan is moved into odom once: de-skewed point by point to its stamp
(:class:`~pipeline.geometry.deskew.Deskewer`: every point by the odometry pose at its
own time, relative to the stamp, as registration and mapping do), then by the
extrinsic and its registered pose. Then, per sample, it goes into the anchor's local
frame: yaw-only rotation about the anchor,
``z`` relative to the anchor's base_link (DESIGN §2). Points farther than
``crop_radius_m`` horizontally are dropped, then each frame is downsampled on its
own: one point per occupied ``voxel_m`` voxel, the centroid of its points, so frames
keep their own geometry and the frame index stays exact. Voxel order is the sorted
voxel key order, which makes rows reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import MissingDataError
from pipeline.geometry.deskew import DeskewCounts, Deskewer
from pipeline.geometry.obstacles import Clearance
from pipeline.geometry.transforms import se3, static_transform
from pipeline.io.extracted import SCANS

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

    from pipeline.io.extracted import ExtractFolder
    from pipeline.labelling.inputs import Poses

BASE_FRAME = "base_link"


@dataclass(frozen=True)
class CloudSpec:
    """How sample clouds are built and which of their points are obstacles.

    Attributes:
        crop_radius_m: horizontal crop radius (params ``shard.crop_radius_m``).
        voxel_m: per-frame voxel (params ``shard.voxel_m``).
        clearance: the obstacle band and the collision test (params ``metrics``).
    """

    crop_radius_m: float = 30.0
    voxel_m: float = 0.1
    clearance: Clearance = field(default_factory=Clearance)

    @classmethod
    def from_params(cls, params: Path | None) -> CloudSpec:
        """From a params file's ``shard`` (crop, voxel) and ``metrics`` (band) sections."""
        from pipeline.config import section

        shard = section("shard", params)
        return cls(
            crop_radius_m=float(shard.get("crop_radius_m", cls.crop_radius_m)),
            voxel_m=float(shard.get("voxel_m", cls.voxel_m)),
            clearance=Clearance.from_metrics(section("metrics", params)),
        )


# keys are packed into one int64: 21 bits per axis (+-1M voxels, +-100 km at 0.1 m)
_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


def to_local(points_odom: np.ndarray, anchor_xyz: np.ndarray, anchor_yaw: float) -> np.ndarray:
    """(N, 3) odom points into the anchor's local frame (yaw only, z relative to base_link)."""
    c, s = math.cos(anchor_yaw), math.sin(anchor_yaw)
    d = np.asarray(points_odom, dtype=np.float64) - np.asarray(anchor_xyz, dtype=np.float64)
    out = np.empty_like(d)
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2] = d[:, 2]
    return out


def voxel_centroids(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One centroid per occupied voxel of (N, 3) points, in voxel-key order."""
    if len(points) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    keys = np.floor(points / voxel_m).astype(np.int64) + _KEY_OFFSET
    packed = (keys[:, 0] << (2 * _KEY_BITS)) | (keys[:, 1] << _KEY_BITS) | keys[:, 2]
    uniq, inverse, counts = np.unique(packed, return_inverse=True, return_counts=True)
    sums = np.zeros((len(uniq), 3))
    for axis in range(3):
        sums[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(uniq))
    return np.asarray(sums / counts[:, None], dtype=np.float32)


def merge_frames(
    frames_odom: list[np.ndarray],
    anchor_xyz: np.ndarray,
    anchor_yaw: float,
    crop_radius_m: float,
    voxel_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The sample cloud from frames newest first.

    Args:
        frames_odom: per frame (N_i, 3) points in odom, newest first.
        anchor_xyz: (3,) anchor base_link position in odom.
        anchor_yaw: anchor heading.
        crop_radius_m: horizontal crop radius.
        voxel_m: voxel size.

    Returns:
        (N, 3) float32 local points and (N,) uint8 frame index (0 = newest).
    """
    clouds: list[np.ndarray] = []
    index: list[np.ndarray] = []
    for f, pts in enumerate(frames_odom):
        local = to_local(pts, anchor_xyz, anchor_yaw)
        keep = local[:, 0] ** 2 + local[:, 1] ** 2 <= crop_radius_m**2
        vox = voxel_centroids(local[keep], voxel_m)
        clouds.append(vox)
        index.append(np.full(len(vox), f, dtype=np.uint8))
    if not clouds:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.uint8)
    return np.concatenate(clouds), np.concatenate(index)


def scan_deskewer(
    folder: ExtractFolder, poses: Poses, counts: DeskewCounts | None = None
) -> Deskewer:
    """The de-skewer of a bag's scans: its odometry, else its registered trajectory."""
    if folder.has_odometry:
        return Deskewer.from_odom(folder.odom(), counts)
    rows = poses.track_rows()
    return Deskewer(poses.stamp_ns[rows], poses.xyz[rows], poses.quat[rows], counts)


def iter_sample_clouds(
    folder: ExtractFolder,
    poses: Poses,
    frames: np.ndarray,
    crop_radius_m: float,
    voxel_m: float,
    *,
    deskew: bool = True,
    deskew_counts: DeskewCounts | None = None,
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """The sample cloud of every row of ``frames``, streaming the bag's scans once.

    Args:
        folder: the bag's extract folder.
        poses: its registered poses (every scan in ``frames`` must have a usable one).
        frames: (R, C) scan indices per row, the anchor's scan first; rows must be in
            non-decreasing order of their newest frame (anchor stamp order).
        crop_radius_m: horizontal crop radius.
        voxel_m: per-frame voxel size.
        deskew: de-skew every scan point by point (:func:`scan_deskewer`); False moves
            the raw points by their stamp pose only.
        deskew_counts: tallies, per scan used, whether it was de-skewed or fell back to
            its raw points (no per-point time, or no pose covering the sweep), for the
            caller's report.

    Yields:
        ``(row, xyz, frame_index)`` in row order; consecutive rows with the same anchor
        share one cloud. Only the scans that pending rows still need stay in memory.
    """
    n = len(frames)
    if n == 0:
        return
    tf = folder.tf_static()
    where = str(folder.path)
    ready_at = frames.max(axis=1)
    oldest_needed = np.minimum.accumulate(frames.min(axis=1)[::-1])[::-1]
    needed = set(np.unique(frames).tolist())
    cache: dict[int, np.ndarray] = {}
    extrinsic: dict[str, np.ndarray] = {}
    last: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None
    deskewer = scan_deskewer(folder, poses, deskew_counts) if deskew else None
    nxt = 0
    for scan in folder.iter_scans(with_time=deskewer is not None):
        if scan.index in needed:
            if scan.frame_id not in extrinsic:
                extrinsic[scan.frame_id] = static_transform(
                    tf, BASE_FRAME, scan.frame_id or BASE_FRAME, where
                )
            r = poses.row_of_scan[scan.index]
            t_odom = se3(poses.xyz[r], poses.quat[r]) @ extrinsic[scan.frame_id]
            xyz = scan.xyz
            if deskewer is not None:
                # in the sensor frame (small coordinates, float32), then to odom in float64
                xyz = deskewer.apply(xyz, scan.t_offset, scan.stamp_ns, extrinsic[scan.frame_id])
            cache[scan.index] = np.asarray(xyz, dtype=np.float64) @ t_odom[:3, :3].T + t_odom[:3, 3]
        while nxt < n and ready_at[nxt] <= scan.index:
            a = int(frames[nxt, 0])
            if last is None or last[0] != a:
                r = poses.row_of_scan[a]
                last = (
                    a,
                    merge_frames(
                        [cache[int(f)] for f in frames[nxt]],
                        poses.xyz[r],
                        float(poses.yaw[r]),
                        crop_radius_m,
                        voxel_m,
                    ),
                )
            yield nxt, last[1][0], last[1][1]
            nxt += 1
            if nxt < n:
                for k in [k for k in cache if k < oldest_needed[nxt]]:
                    del cache[k]
        if nxt >= n:
            return
    raise MissingDataError(
        f"{where}: {SCANS} lacks scans the labels use (up to index {int(ready_at[-1])}); "
        "the labels are stale: re-run 'drift-data label --force'"
    )
