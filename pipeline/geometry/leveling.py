"""Gravity leveling of a registered trajectory from the terrain it drove on.

LiDAR plus planar odometry cannot observe the robot's tilt at the first scan,
so the registered map inherits it and the trajectory climbs or sinks along a
tilted plane, by distance × tilt. Over a long drive on gently uneven ground the
driven path is level on average; rotating everything so that the plane fitted
to the path is horizontal removes that tilt. Directions the drive does not span
(a straight line) are left alone.
"""

from __future__ import annotations

import numpy as np


def leveling_transform(positions: np.ndarray, min_extent_m: float) -> np.ndarray:
    """(4, 4) rotation about the first position that makes the path's best-fit plane level.

    Args:
        positions: (N, 3) registered positions (finite rows only).
        min_extent_m: a principal direction of the path's xy spread shorter than
            this (standard deviation) is not used to estimate the tilt.

    Returns:
        The transform to left-multiply every pose (and map point) with; identity
        when the path does not span enough ground.
    """
    out = np.eye(4)
    if positions.shape[0] < 3:
        return out
    xy = positions[:, :2] - positions[:, :2].mean(axis=0)
    z = positions[:, 2] - positions[:, 2].mean()
    evals, evecs = np.linalg.eigh(np.cov(xy.T))
    slope = np.zeros(2)
    for k in range(2):
        if np.sqrt(max(evals[k], 0.0)) < min_extent_m:
            continue
        u = xy @ evecs[:, k]
        slope += evecs[:, k] * float(np.dot(u, z) / np.dot(u, u))
    if not slope.any():
        return out
    # plane z = slope · xy has the upward normal (-sx, -sy, 1); rotate it onto +z
    n = np.array([-slope[0], -slope[1], 1.0])
    n /= np.linalg.norm(n)
    axis = np.cross(n, [0.0, 0.0, 1.0])
    s, c = float(np.linalg.norm(axis)), float(n[2])
    if s < 1e-12:
        return out
    k_mat = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) / s
    rot = np.eye(3) + s * k_mat + (1 - c) * (k_mat @ k_mat)
    p0 = positions[0]
    out[:3, :3] = rot
    out[:3, 3] = p0 - rot @ p0
    return out
