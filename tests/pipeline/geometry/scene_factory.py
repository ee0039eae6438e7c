"""Test helpers: synthetic LiDAR scenes and hand-built extract folders.

Reusable by later stages' tests: import this module (its folder is on
``sys.path`` under pytest's default import mode; other test folders add it, see
``tests/pipeline/grids/conftest.py``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.geometry.transforms import quat_from_yaw, se3
from schemas import schema_metadata, spec

LIDAR_FRAME = "velodyne"
LIDAR_HEIGHT = 0.7
VLP16_ELEVATIONS_DEG = np.linspace(-15.0, 15.0, 16)


@dataclass(frozen=True)
class Box:
    """An axis-aligned obstacle: min corner and max corner (x, y, z)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def structured_scene() -> list[Box]:
    """Walls and posts around the origin (a corridor with a side room and pillars)."""
    return [
        Box((-20.0, 6.0, 0.0), (25.0, 6.3, 2.5)),  # north wall
        Box((-20.0, -6.3, 0.0), (25.0, -6.0, 2.5)),  # south wall
        Box((25.0, -6.3, 0.0), (25.3, 6.3, 2.5)),  # east wall
        Box((-20.3, -6.3, 0.0), (-20.0, 6.3, 2.5)),  # west wall
        Box((4.0, 2.0, 0.0), (4.3, 2.3, 1.8)),  # posts
        Box((10.0, -3.0, 0.0), (10.3, -2.7, 1.8)),
        Box((-5.0, -2.5, 0.0), (-4.7, -2.2, 1.8)),
        Box((16.0, 1.0, 0.0), (17.0, 4.0, 1.0)),  # a crate
        Box((-12.0, 2.0, 0.0), (-11.7, 2.3, 1.8)),
    ]


def ray_cast(
    t_world_lidar: np.ndarray,
    boxes: list[Box],
    n_azimuth: int = 720,
    elevations_deg: np.ndarray = VLP16_ELEVATIONS_DEG,
    max_range: float = 40.0,
    ground_z: float = 0.0,
    noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
    ground_slope: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Simulated spinning LiDAR: (N, 3) float32 hits in the LiDAR frame.

    Rays hit the ground plane ``z = ground_z + sx * x + sy * y`` and the boxes
    (whose z extents are relative to the world, not the slope); misses return nothing.
    """
    az = np.linspace(-np.pi, np.pi, n_azimuth, endpoint=False)
    el = np.radians(np.asarray(elevations_deg))
    azg, elg = np.meshgrid(az, el)
    d_local = np.stack(
        [np.cos(elg) * np.cos(azg), np.cos(elg) * np.sin(azg), np.sin(elg)], axis=-1
    ).reshape(-1, 3)
    rot = t_world_lidar[:3, :3]
    origin = t_world_lidar[:3, 3]
    d = d_local @ rot.T
    best = np.full(d.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        sx, sy = ground_slope
        tg = (ground_z + sx * origin[0] + sy * origin[1] - origin[2]) / (
            d[:, 2] - sx * d[:, 0] - sy * d[:, 1]
        )
        best = np.where((tg > 0) & np.isfinite(tg), tg, best)
        if boxes:
            lo = np.array([b.lo for b in boxes])[None]
            hi = np.array([b.hi for b in boxes])[None]
            inv = 1.0 / d[:, None, :]
            t1 = (lo - origin) * inv
            t2 = (hi - origin) * inv
            tmin = np.nanmax(np.minimum(t1, t2), axis=2)
            tmax = np.nanmin(np.maximum(t1, t2), axis=2)
            hit = (tmax >= tmin) & (tmax > 0)
            tbox = np.where(hit, np.maximum(tmin, 0.0), np.inf).min(axis=1)
            best = np.minimum(best, tbox)
    ok = best <= max_range
    r = best[ok]
    if noise_m > 0:
        r = r + (rng or np.random.default_rng(0)).normal(0.0, noise_m, r.shape[0])
    return (d_local[ok] * r[:, None]).astype(np.float32)


def moving_sweep(
    poses_at: list[np.ndarray], boxes: list[Box], period: float = 0.1, n_azimuth: int = 720
) -> tuple[np.ndarray, np.ndarray]:
    """A sweep taken while moving: slice k of the azimuths is seen from ``poses_at[k]``.

    Returns:
        (N, 3) float32 points, each in the sensor frame at its own firing time, and
        (N,) float32 firing times after the sweep start.
    """
    k_n = len(poses_at)
    pts, times = [], []
    for k, pose in enumerate(poses_at):
        p = ray_cast(pose, boxes, n_azimuth=n_azimuth)
        az = np.arctan2(p[:, 1], p[:, 0])
        lo = -np.pi + 2 * np.pi * k / k_n
        sel = (az >= lo) & (az < lo + 2 * np.pi / k_n)
        pts.append(p[sel])
        times.append(np.full(int(sel.sum()), period * k / k_n, dtype=np.float32))
    return np.concatenate(pts), np.concatenate(times)


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """T_world_base for a planar pose."""
    return se3(np.array([x, y, z]), quat_from_yaw(np.array(yaw)))


def lidar_extrinsic() -> np.ndarray:
    """T_base_lidar of the test robot (LiDAR 0.7 m above base_link, level)."""
    return se3(np.array([0.0, 0.0, LIDAR_HEIGHT]), np.array([0.0, 0.0, 0.0, 1.0]))


def tf_static_entries() -> list[dict[str, Any]]:
    """tf_static.json content: base_link -> top_plate -> velodyne (a two-link chain)."""
    ident = [0.0, 0.0, 0.0, 1.0]
    return [
        {
            "parent": "base_link",
            "child": "top_plate",
            "translation": [0, 0, 0.3],
            "rotation": ident,
        },
        {
            "parent": "top_plate",
            "child": LIDAR_FRAME,
            "translation": [0.0, 0.0, LIDAR_HEIGHT - 0.3],
            "rotation": ident,
        },
    ]


def odom_from_planar(stamps_ns: np.ndarray, xyyaw: np.ndarray) -> dict[str, np.ndarray]:
    """Odometry columns for planar poses (velocities from finite differences)."""
    q = quat_from_yaw(xyyaw[:, 2])
    dt = np.gradient(stamps_ns.astype(np.float64) * 1e-9) if stamps_ns.shape[0] > 1 else np.ones(1)
    return {
        "stamp_ns": stamps_ns.astype(np.int64),
        "x": xyyaw[:, 0],
        "y": xyyaw[:, 1],
        "z": np.zeros(stamps_ns.shape[0]),
        "qx": q[:, 0],
        "qy": q[:, 1],
        "qz": q[:, 2],
        "qw": q[:, 3],
        "vx": np.gradient(xyyaw[:, 0]) / dt if stamps_ns.shape[0] > 1 else np.zeros(1),
        "vy": np.zeros(stamps_ns.shape[0]),
        "wz": np.gradient(xyyaw[:, 2]) / dt if stamps_ns.shape[0] > 1 else np.zeros(1),
    }


def make_extract_folder(
    root: Path,
    scans: list[tuple[int, np.ndarray]],
    odom: dict[str, np.ndarray] | None,
    tf: list[dict[str, Any]] | None,
    name: str = "0123abcd_testbag",
    frame_id: str = LIDAR_FRAME,
    source: str | None = None,
    t_offsets: list[np.ndarray] | None = None,
) -> Path:
    """Write ``root/name/`` as ``drift-data extract`` would.

    Args:
        root: parent folder (e.g. ``tmp_path / "extract"``).
        scans: (stamp_ns, (N, 3) float32 points in the LiDAR frame) per scan.
        odom: odometry columns (as :func:`odom_from_planar` gives), or None for none.
        tf: tf_static.json entries, or None to omit the file.
        name: the folder name (bag_id).
        frame_id: header frame of the scans.
        source: the manifest's source path (default ``/logs/<stem>.mcap``).
        t_offsets: per-scan point times after the stamp (seconds), or None for none.

    Returns:
        The folder.
    """
    folder = Path(root) / name
    folder.mkdir(parents=True, exist_ok=True)
    stem = name.split("_", 1)[-1]
    src = source or f"/logs/{stem}.mcap"
    stamps = [int(s) for s, _ in scans]
    manifest = {
        "source": src,
        "format": "mcap",
        "sha256": "0" * 64,
        "topics": {"lidar": "/velodyne_points", "odom": "/odom" if odom is not None else None},
        "message_counts": {"/velodyne_points": len(scans)},
        "time_range_ns": [min(stamps, default=0), max(stamps, default=0)],
        "warnings": [],
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    ssch = spec("scans").schema
    f32 = pa.list_(pa.float32())
    cols = {
        "stamp_ns": pa.array(stamps, pa.int64()),
        "log_time_ns": pa.array(stamps, pa.int64()),
        "frame_id": pa.array([frame_id] * len(scans), pa.string()),
        "n_points": pa.array([int(p.shape[0]) for _, p in scans], pa.int32()),
        "x": pa.array([p[:, 0].astype(np.float32) for _, p in scans], f32),
        "y": pa.array([p[:, 1].astype(np.float32) for _, p in scans], f32),
        "z": pa.array([p[:, 2].astype(np.float32) for _, p in scans], f32),
        "intensity": pa.nulls(len(scans), f32),
        "ring": pa.nulls(len(scans), pa.list_(pa.uint16())),
        "t_offset": pa.array([t.astype(np.float32) for t in t_offsets], f32)
        if t_offsets is not None
        else pa.nulls(len(scans), f32),
    }
    table = pa.table(
        [cols[f.name] for f in ssch], schema=ssch.with_metadata(schema_metadata("scans"))
    )
    pq.write_table(table, folder / "scans.parquet", compression="zstd")
    if odom is not None:
        osch = spec("odom").schema
        m = odom["stamp_ns"].shape[0]
        ocols = {k: pa.array(v) for k, v in odom.items()}
        ocols["frame_id"] = pa.array(["odom"] * m, pa.string())
        ocols["child_frame_id"] = pa.array(["base_link"] * m, pa.string())
        otable = pa.table(
            [ocols[f.name].cast(f.type) for f in osch],
            schema=osch.with_metadata(schema_metadata("odom")),
        )
        pq.write_table(otable, folder / "odom.parquet", compression="zstd")
    if tf is not None:
        (folder / "tf_static.json").write_text(json.dumps(tf))
    return folder


def write_truth(path: Path, stamps_ns: np.ndarray, xyyaw: np.ndarray) -> Path:
    """A ground-truth side file (schema ``truth``) for planar poses."""
    q = quat_from_yaw(xyyaw[:, 2])
    tsch = spec("truth").schema
    cols = {
        "stamp_ns": pa.array(stamps_ns, pa.int64()),
        "x": pa.array(xyyaw[:, 0]),
        "y": pa.array(xyyaw[:, 1]),
        "z": pa.array(np.zeros(stamps_ns.shape[0])),
        "qx": pa.array(q[:, 0]),
        "qy": pa.array(q[:, 1]),
        "qz": pa.array(q[:, 2]),
        "qw": pa.array(q[:, 3]),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.table(
        [cols[f.name] for f in tsch], schema=tsch.with_metadata(schema_metadata("truth"))
    )
    pq.write_table(table, path)
    return path


@dataclass(frozen=True)
class Drive:
    """A synthetic drive: true poses, drifting odometry and the scans it saw."""

    scan_stamps: np.ndarray
    truth_xyyaw: np.ndarray  # at the odometry stamps
    odom_stamps: np.ndarray
    odom_xyyaw: np.ndarray
    scans: list[tuple[int, np.ndarray]]


def simulated_drive(
    n_scans: int = 40,
    speed: float = 1.0,
    yaw_rate: float = 0.05,
    yaw_drift: float = 0.02,
    scale_drift: float = 0.05,
    boxes: list[Box] | None = None,
    n_azimuth: int = 720,
    noise_m: float = 0.01,
    start: tuple[float, float, float] = (-8.0, 0.0, 0.0),
) -> Drive:
    """Drive through ``structured_scene`` at 10 Hz scans, 50 Hz odometry with drift.

    Odometry integrates the true velocities with a scale error and a yaw-rate bias.
    """
    boxes = structured_scene() if boxes is None else boxes
    odom_dt = 0.02
    n_odom = round((n_scans - 1) * 0.1 / odom_dt) + 1
    t = np.arange(n_odom) * odom_dt
    yaw = start[2] + yaw_rate * t
    x = start[0] + np.concatenate([[0], np.cumsum(speed * np.cos(yaw[:-1]) * odom_dt)])
    y = start[1] + np.concatenate([[0], np.cumsum(speed * np.sin(yaw[:-1]) * odom_dt)])
    truth = np.stack([x, y, yaw], axis=1)
    oyaw = start[2] + (yaw_rate + yaw_drift) * t
    ov = speed * (1.0 + scale_drift)
    ox = start[0] + np.concatenate([[0], np.cumsum(ov * np.cos(oyaw[:-1]) * odom_dt)])
    oy = start[1] + np.concatenate([[0], np.cumsum(ov * np.sin(oyaw[:-1]) * odom_dt)])
    odom = np.stack([ox, oy, oyaw], axis=1)
    t0 = 1_000_000_000
    odom_stamps = t0 + np.round(t * 1e9).astype(np.int64)
    scan_stamps = odom_stamps[:: round(0.1 / odom_dt)][:n_scans]
    rng = np.random.default_rng(1)
    ext = lidar_extrinsic()
    scans = []
    for k, s in enumerate(scan_stamps):
        j = k * round(0.1 / odom_dt)
        pose = planar_pose(*truth[j]) @ ext
        scans.append((int(s), ray_cast(pose, boxes, n_azimuth=n_azimuth, noise_m=noise_m, rng=rng)))
    return Drive(scan_stamps, truth, odom_stamps, odom, scans)


def truth_layout(
    boxes: list[Box], origin: tuple[float, float], shape: tuple[int, int], resolution: float
) -> np.ndarray:
    """uint8 grid (100 occupied, 0 free) whose cells have their centre inside a box footprint."""
    iy, ix = np.mgrid[0 : shape[0], 0 : shape[1]]
    cx = origin[0] + (ix + 0.5) * resolution
    cy = origin[1] + (iy + 0.5) * resolution
    grid = np.zeros(shape, dtype=np.uint8)
    for b in boxes:
        inside = (cx >= b.lo[0]) & (cx <= b.hi[0]) & (cy >= b.lo[1]) & (cy <= b.hi[1])
        grid[inside] = 100
    return grid


def write_truth_layout(
    path: Path,
    boxes: list[Box],
    origin: tuple[float, float],
    shape: tuple[int, int],
    resolution: float,
) -> Path:
    """A true obstacle layout side file (``<stem>.occupancy.npz``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        grid=truth_layout(boxes, origin, shape, resolution),
        origin=np.asarray(origin, dtype=np.float64),
        resolution=np.float64(resolution),
    )
    return path


def occupancy_from_scans(
    cfg: Any, scans: list[tuple[np.ndarray, np.ndarray]], xy: np.ndarray
) -> tuple[Any, Any]:
    """(OccupancyMap, OccupancyEvidence) of ``scans`` ((sensor, odom points) pairs) on a grid
    covering ``xy`` (N, 2), with the map's two passes (ground, then evidence); ``cfg`` is a
    :class:`~pipeline.grids.mapping.MapConfig`."""
    from pipeline.grids.occupancy import OccupancyEvidence, grid_extent, inflate
    from pipeline.grids.occupancy_map import OccupancyMap

    origin, shape = grid_extent(xy, cfg.max_range_m + cfg.pad_m, cfg.resolution_m)
    ev = OccupancyEvidence(cfg.evidence_config(), origin, shape)
    for sensor, pts in scans:
        ev.add_ground_candidates(sensor, pts)
    ev.finish_ground()
    for sensor, pts in scans:
        ev.add_scan(sensor, pts)
    grid = ev.classify()
    lethal, cost = inflate(grid, cfg.resolution_m, cfg.inflation_m, 1.0, 0.5, cfg.unknown_is_lethal)
    return OccupancyMap(grid, lethal, cost, origin, cfg.resolution_m, cfg.inflation_m), ev
