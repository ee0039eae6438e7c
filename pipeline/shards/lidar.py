"""The sample's LiDAR: the last scans in the anchor's local frame, cropped and voxelized.

Each scan is moved into odom once (extrinsic, then its registered pose) and then,
per sample, into the anchor's local frame: yaw-only rotation about the anchor,
``z`` relative to the anchor's base_link (DESIGN §2). Points farther than
``crop_radius_m`` horizontally are dropped, then each frame is downsampled on its
own: one point per occupied ``voxel_m`` voxel, the centroid of its points, so frames
keep their own geometry and the frame index stays exact. Voxel order is the sorted
voxel key order, which makes rows reproducible.
"""

from __future__ import annotations

import math

import numpy as np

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
