"""Test helper: one LiDAR sweep of a post, taken during a 2 rad/s swerve, with exact truth.

A spinning 16-beam LiDAR fires column by column over one 0.1 s sweep; each column's
rays leave from the sensor pose at that column's own time, on a robot that turns at
``yaw_rate`` while driving forward (an exact circular arc). Rays are intersected
analytically with one vertical cylinder (the post), so every point has its exact
firing time and its exact position in the sensor frame at the scan stamp: the truth a
de-skew must reproduce. Odometry samples the same arc at 50 Hz.

Importable from other test folders (they put ``tests/pipeline/geometry`` on sys.path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scene_factory import LIDAR_HEIGHT, VLP16_ELEVATIONS_DEG, lidar_extrinsic, odom_from_planar

from pipeline.geometry.transforms import quat_from_yaw, se3, se3_inverse

NS = 1_000_000_000


@dataclass(frozen=True)
class SwerveSweep:
    """One sweep during a swerve.

    Attributes:
        stamp_ns: the scan stamp (the sweep's start).
        xyz: (N, 3) float32 post points, each in the sensor frame at its firing time.
        t_offset: (N,) float32 firing times after the stamp.
        truth: (N, 3) the same points in the sensor frame at the stamp (exact).
        odom: 50 Hz odometry columns of the drive (as ``ExtractFolder.odom`` gives).
        pose: (3,) the robot's (x, y, yaw) at the stamp.
        post_xy: (2,) the post's axis in the world.
        post_radius: its radius.
        t_base_lidar: (4, 4) the LiDAR extrinsic (scene_factory's).
    """

    stamp_ns: int
    xyz: np.ndarray
    t_offset: np.ndarray
    truth: np.ndarray
    odom: dict[str, np.ndarray]
    pose: np.ndarray
    post_xy: np.ndarray
    post_radius: float
    t_base_lidar: np.ndarray


def arc_xyyaw(t: np.ndarray, speed: float, yaw_rate: float) -> np.ndarray:
    """(x, y, yaw) at times ``t`` of a drive from the origin (heading +x) on a circular arc."""
    yaw = yaw_rate * t
    r = speed / yaw_rate
    return np.stack([r * np.sin(yaw), r * (1.0 - np.cos(yaw)), yaw], axis=1)


def swerve_sweep(
    yaw_rate: float = 2.0,
    speed: float = 1.0,
    post_range_m: float = 10.0,
    post_bearing: float = 2.6,
    post_radius: float = 0.15,
    period_s: float = 0.1,
    n_columns: int = 1800,
    t_stamp_s: float = 1.0,
) -> SwerveSweep:
    """The sweep that starts ``t_stamp_s`` into the drive.

    ``post_bearing`` (radians, from the robot's heading at the stamp) picks where in the
    sweep the post is seen: columns fire from azimuth -pi at the stamp to +pi at the end,
    so the default 2.6 rad is seen about 0.09 s into the sweep, when the robot has
    turned ~0.18 rad since the stamp (~1.8 m at 10 m).
    """
    stamp_ns = NS + round(t_stamp_s * NS)
    pose = arc_xyyaw(np.array([t_stamp_s]), speed, yaw_rate)[0]
    heading = pose[2] + post_bearing
    post = pose[:2] + post_range_m * np.array([np.cos(heading), np.sin(heading)])
    ext = lidar_extrinsic()

    tc = np.arange(n_columns) * period_s / n_columns  # firing time of each column
    az = -np.pi + 2 * np.pi * np.arange(n_columns) / n_columns
    el = np.radians(VLP16_ELEVATIONS_DEG)
    poses = arc_xyyaw(t_stamp_s + tc, speed, yaw_rate)  # (C, 3)
    # rays: column-major order (column by column, rings ascending), like a driver emits
    azg, elg = np.meshgrid(az, el, indexing="ij")
    d_local = np.stack(
        [np.cos(elg) * np.cos(azg), np.cos(elg) * np.sin(azg), np.sin(elg)], axis=-1
    )  # (C, R, 3) in the (level) LiDAR frame
    yaw = poses[:, 2][:, None]
    dx = np.cos(yaw) * d_local[..., 0] - np.sin(yaw) * d_local[..., 1]
    dy = np.sin(yaw) * d_local[..., 0] + np.cos(yaw) * d_local[..., 1]
    ox = (poses[:, 0] - post[0])[:, None]
    oy = (poses[:, 1] - post[1])[:, None]
    # |o + s d - c|^2 = r^2 in xy, nearest positive root
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - post_radius**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / (2 * a)
    z_hit = LIDAR_HEIGHT + s * d_local[..., 2]
    hit = (disc > 0) & (s > 0) & (z_hit > 0.0) & (z_hit < 2.0)
    ci, ri = np.nonzero(hit)
    xyz = d_local[ci, ri] * s[ci, ri][:, None]  # in the LiDAR frame at the firing time
    t_offset = tc[ci]
    # truth: world point -> LiDAR frame at the stamp
    t_world_lidar = (
        se3(np.column_stack([poses[ci, :2], np.zeros(len(ci))]), quat_from_yaw(poses[ci, 2])) @ ext
    )
    world = np.einsum("nij,nj->ni", t_world_lidar[:, :3, :3], xyz) + t_world_lidar[:, :3, 3]
    at_stamp = se3_inverse(se3(np.array([*pose[:2], 0.0]), quat_from_yaw(pose[2])) @ ext)
    truth = world @ at_stamp[:3, :3].T + at_stamp[:3, 3]

    to = np.arange(0.0, t_stamp_s + 1.0 + 1e-9, 0.02)
    odom = odom_from_planar(NS + np.round(to * NS).astype(np.int64), arc_xyyaw(to, speed, yaw_rate))
    return SwerveSweep(
        stamp_ns=stamp_ns,
        xyz=xyz.astype(np.float32),
        t_offset=t_offset.astype(np.float32),
        truth=truth,
        odom=odom,
        pose=pose,
        post_xy=post,
        post_radius=post_radius,
        t_base_lidar=ext,
    )
