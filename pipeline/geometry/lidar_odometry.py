"""LiDAR-only odometry with KISS-ICP, for logs that carry no wheel odometry or TF.

``drift-data register --odometry lidar`` runs KISS-ICP (the ``kiss-icp`` package) over the
extracted scans in order and returns the base frame's pose per scan, in a frame whose
origin is the first scan's base pose, as an odometry table that the rest of ``register``
uses as it would use wheel odometry (the guess of each scan, the de-skew poses, the map).

- Per-point time: each scan's ``t_offset`` normalised to [0, 1] over the scan is what
  KISS-ICP's de-skew reads; a scan without it is registered as one rigid sweep.
- The LiDAR-to-base extrinsic comes from the bag's static TF like everywhere else; when
  the bag links no ``base_frame`` to the LiDAR frame, the LiDAR frame is the base (noted
  in the report).
- KISS-ICP runs on one thread (``max_num_threads=1``): its parallel reductions would
  otherwise make the poses depend on the thread count, and the same log must give the
  same bytes.
- The voxel size follows KISS-ICP's own rule (max range / 100) unless ``voxel_m`` is
  given; ranges are clipped to ``[min_range_m, max_range_m]``. ``bench/probe_lidar_odom.py``
  tries other voxels and de-skew off against the simulator's truth (docs/DECISIONS.md
  "LiDAR-only odometry is a command-line choice").
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.errors import MissingDataError, UsageError
from pipeline.geometry.transforms import se3_compose, se3_inverse, se3_parts

if TYPE_CHECKING:
    from collections.abc import Callable

    from pipeline.io.extracted import ExtractFolder


@dataclass(frozen=True)
class LidarOdometry:
    """KISS-ICP's track of the base frame, one row per scan (NaN where a scan was empty)."""

    stamp_ns: np.ndarray
    position: np.ndarray
    quat: np.ndarray
    record: dict[str, Any]

    def table(self) -> dict[str, np.ndarray]:
        """The odometry columns (``ExtractFolder.odom``) of the scans that have a pose:
        the poses, and the base frame's forward/lateral speed and yaw rate by central
        differences over the scans' stamps."""
        ok = np.isfinite(self.position).all(axis=1)
        t = self.stamp_ns[ok]
        pos, q = self.position[ok], self.quat[ok]
        cols: dict[str, np.ndarray] = {"stamp_ns": t}
        for k, c in zip(("x", "y", "z"), pos.T, strict=True):
            cols[k] = c
        for k, c in zip(("qx", "qy", "qz", "qw"), q.T, strict=True):
            cols[k] = c
        yaw = np.unwrap(
            np.arctan2(
                2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)
            )
        )
        if len(t) >= 2:
            ts = (t - t[0]) * 1e-9
            vxw, vyw = np.gradient(pos[:, 0], ts), np.gradient(pos[:, 1], ts)
            wz = np.gradient(yaw, ts)
        else:
            vxw = vyw = wz = np.zeros(len(t))
        c, s = np.cos(yaw), np.sin(yaw)
        cols["vx"], cols["vy"], cols["wz"] = c * vxw + s * vyw, -s * vxw + c * vyw, wz
        return cols


def kiss_icp_track(
    folder: ExtractFolder,
    extrinsic: Callable[[str], np.ndarray | None],
    *,
    min_range_m: float,
    max_range_m: float = 100.0,
    voxel_m: float | None = None,
    deskew: bool = True,
    on_scan: Callable[[], None] | None = None,
) -> LidarOdometry:
    """Run KISS-ICP over ``folder``'s scans; ``extrinsic(frame)`` gives ``T_base_lidar``
    (None: no link, the LiDAR frame is the base). ``voxel_m`` None: KISS-ICP's rule."""
    try:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP
    except ImportError:  # pragma: no cover - kiss-icp is a dependency
        raise UsageError(
            "--odometry lidar needs the kiss-icp package: pip install 'kiss-icp>=1.3'"
        ) from None
    config = KISSConfig()
    config.data.max_range = float(max_range_m)
    config.data.min_range = float(min_range_m)
    config.data.deskew = deskew
    config.mapping.voxel_size = float(max_range_m) / 100.0 if voxel_m is None else float(voxel_m)
    config.registration.max_num_threads = 1
    odometry = KissICP(config)
    stamps = folder.scan_stamps
    n = stamps.shape[0]
    position = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    t_base_lidar: np.ndarray | None = None
    frames: dict[str, str] = {}
    first_base: np.ndarray | None = None
    registered = 0
    for scan in folder.iter_scans(with_time=True):
        if on_scan is not None:
            on_scan()
        if scan.xyz.shape[0] == 0:
            continue
        if scan.frame_id not in frames:
            t = extrinsic(scan.frame_id)
            frames[scan.frame_id] = "static TF" if t is not None else "none (LiDAR frame)"
            t_base_lidar = t if t is not None else np.eye(4)
        assert t_base_lidar is not None
        xyz = np.asarray(scan.xyz, dtype=np.float64)
        t_off = scan.t_offset
        if t_off is not None and t_off.size == xyz.shape[0] and np.ptp(t_off) > 0:
            times = (t_off - t_off.min()) / np.ptp(t_off)
        else:
            times = np.zeros(xyz.shape[0])
        odometry.register_frame(xyz, np.asarray(times, dtype=np.float64))
        # KISS-ICP's pose is T_odom_lidar of the sweep; the base pose relative to the first
        base = se3_compose(np.asarray(odometry.last_pose), se3_inverse(t_base_lidar))
        if first_base is None:
            first_base = base
        rel = se3_compose(se3_inverse(first_base), base)
        position[scan.index], quat[scan.index] = se3_parts(rel)
        registered += 1
    if registered == 0:
        raise MissingDataError(
            f"{folder.path}: no scan with points to run LiDAR odometry on; check the LiDAR "
            "topic chosen at extraction"
        )
    record = {
        "odometry": "lidar",
        "method": f"KISS-ICP (kiss-icp {metadata.version('kiss-icp')})",
        "voxel_m": config.mapping.voxel_size,
        "deskew": config.data.deskew,
        "range_m": [config.data.min_range, config.data.max_range],
        "threads": 1,
        "scans_registered": registered,
        "extrinsic": frames,
    }
    return LidarOdometry(stamps, position, quat, record)
