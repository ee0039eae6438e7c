"""Test helpers: a corridor world, its occupancy map, poses and extract folder.

Imported by the labelling and shard tests (test folders are not packages: they put
this folder on ``sys.path``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

# the shared extract-folder helpers live beside the geometry tests (folders are not packages)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

from scene_factory import make_extract_folder, odom_from_planar, tf_static_entries

from pipeline.geometry.poses import PoseTrack, write_poses
from pipeline.geometry.transforms import quat_from_yaw
from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap

RES = 0.1
INFLATION_M = 0.45
SCAN_HZ = 10.0
ODOM_HZ = 50.0
SPEED = 1.0
NS = 1_000_000_000


def corridor_map(
    size: tuple[float, float] = (110.0, 40.0), origin: tuple[float, float] = (-5.0, -20.0)
) -> OccupancyMap:
    """Walls at y = +-6 with pillars and a partition with a door; unknown beyond the walls."""
    w, h = int(size[0] / RES), int(size[1] / RES)
    occ = np.zeros((h, w), dtype=bool)
    unknown = np.zeros((h, w), dtype=bool)

    def box(x0: float, y0: float, x1: float, y1: float) -> None:
        ix0, ix1 = int((x0 - origin[0]) / RES), int((x1 - origin[0]) / RES)
        iy0, iy1 = int((y0 - origin[1]) / RES), int((y1 - origin[1]) / RES)
        occ[max(iy0, 0) : iy1, max(ix0, 0) : ix1] = True

    box(-5, 6, 105, 6.3)
    box(-5, -6.3, 105, -6)
    for x in range(8, 100, 9):  # pillars alternating sides of the driven line
        y = 2.0 if (x // 9) % 2 else -2.0
        box(x, y - 0.4, x + 0.8, y + 0.4)
    box(60, -6, 60.3, -1.5)  # a partition with a door at |y| < 1.5
    box(60, 1.5, 60.3, 6)
    iy = np.arange(h) * RES + origin[1] + RES / 2
    unknown[(iy > 6.3) | (iy < -6.3), :] = True
    dist = ndimage.distance_transform_edt(~occ) * RES
    lethal = (dist <= INFLATION_M) | unknown
    cost = np.where(lethal, np.inf, np.exp(-(dist - INFLATION_M))).astype(np.float32)
    grid = np.where(occ, OCCUPIED, np.where(unknown, UNKNOWN, FREE)).astype(np.uint8)
    return OccupancyMap(grid, lethal, cost, np.array(origin, dtype=np.float64), RES, INFLATION_M)


def drive_xyyaw(t: np.ndarray) -> np.ndarray:
    """The robot's planar pose at times ``t`` (s): along x, weaving gently around y = 0."""
    x = 2.0 + SPEED * t
    y = 0.6 * np.sin(2 * np.pi * x / 18.0)
    yaw = np.arctan2(0.6 * 2 * np.pi / 18.0 * np.cos(2 * np.pi * x / 18.0), 1.0)
    return np.stack([x, y, yaw], axis=1)


@dataclass
class World:
    """Roots of one hand-built bag (extract, register and map), all under tmp_path."""

    extract: Path
    register: Path
    map: Path
    bag_id: str
    occ: OccupancyMap
    scan_stamps: np.ndarray


def ring_points(n: int = 120, radius: float = 4.0) -> np.ndarray:
    a = np.linspace(-np.pi, np.pi, n, endpoint=False)
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, -0.5)], axis=1).astype(
        np.float32
    )


def post_points(posts: list[tuple[float, float]], pose: np.ndarray) -> np.ndarray:
    """What the LiDAR at ``pose`` = (x, y, yaw) sees of posts standing at world ``posts``.

    Each post is a 0.2 m radius column 0.1-1.0 m tall on a 3 m patch of ground points, so
    the per-sample ground estimate finds the ground beside it. Points are in the LiDAR
    frame (0.7 m above base_link, scene_factory's extrinsic), within 25 m.
    """
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    z = np.arange(0.1, 1.01, 0.1)
    ring = np.stack([0.2 * np.cos(a), 0.2 * np.sin(a)], axis=1)
    column = np.column_stack([np.tile(ring, (len(z), 1)), np.repeat(z, len(ring))])
    g = np.arange(-1.5, 1.51, 0.25)
    gx, gy = np.meshgrid(g, g)
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    one = np.vstack([column, ground])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    out = []
    for px, py in posts:
        if np.hypot(px - pose[0], py - pose[1]) > 25.0:
            continue
        dx, dy = one[:, 0] + px - pose[0], one[:, 1] + py - pose[1]
        out.append(np.column_stack([c * dx + s * dy, -s * dx + c * dy, one[:, 2] - 0.7]))
    return np.vstack(out).astype(np.float32) if out else np.zeros((0, 3), np.float32)


def make_world(
    root: Path,
    *,
    duration_s: float = 30.0,
    bag_id: str = "0123abcd_corridor",
    odom_gap: tuple[float, float] | None = None,
    gap_poses: tuple[float, float] | None = None,
    with_odom: bool = True,
    empty_scans: bool = False,
    occ: OccupancyMap | None = None,
    t0_ns: int = 1_000 * NS,
    posts: list[tuple[float, float]] | None = None,
) -> World:
    """Write extract/, register/ and map/ for a drive of ``duration_s`` through the corridor.

    Args:
        root: parent folder.
        duration_s: drive length in seconds.
        bag_id: folder name.
        odom_gap: (t_from, t_to) seconds without odometry messages.
        gap_poses: (t_from, t_to) seconds whose poses have source ``gap``.
        with_odom: write odom.parquet.
        empty_scans: every scan has zero points.
        occ: the map (default :func:`corridor_map`).
        t0_ns: the first stamp.
        posts: world (x, y) of posts that the scans see but the map does not have
            (:func:`post_points`), as when the map's evidence from other visits cleared
            them.
    """
    occ = occ if occ is not None else corridor_map()
    ts = np.arange(0.0, duration_s, 1.0 / SCAN_HZ)
    stamps = t0_ns + np.round(ts * NS).astype(np.int64)
    pts = np.zeros((0, 3), np.float32) if empty_scans else ring_points()
    scans = [(int(s), pts) for s in stamps]
    if posts:
        poses_t = drive_xyyaw(ts)
        scans = [
            (st, np.vstack([pts, post_points(posts, p)]))
            for (st, _), p in zip(scans, poses_t, strict=True)
        ]
    to = np.arange(0.0, duration_s + 0.5, 1.0 / ODOM_HZ)
    if odom_gap is not None:
        to = to[(to < odom_gap[0]) | (to > odom_gap[1])]
    odom = odom_from_planar(t0_ns + np.round(to * NS).astype(np.int64), drive_xyyaw(to))
    extract = make_extract_folder(
        root / "extract", scans, odom if with_odom else None, tf_static_entries(), name=bag_id
    )
    pose = drive_xyyaw(ts)
    source = np.array(["icp"] * len(ts), dtype=object)
    if gap_poses is not None:
        source[(ts >= gap_poses[0]) & (ts <= gap_poses[1])] = "gap"
    if empty_scans:
        source[:] = "empty"
    q = quat_from_yaw(pose[:, 2])
    xyz = np.column_stack([pose[:, :2], np.zeros(len(ts))])
    nan = np.full(len(ts), np.nan, dtype=np.float32)
    track = PoseTrack(
        scan_index=np.arange(len(ts), dtype=np.int32),
        stamp_ns=stamps,
        position=xyz,
        quat=q,
        odom_position=xyz,
        odom_quat=q,
        icp_fitness=nan,
        icp_rmse=nan,
        source=source,
    )
    write_poses(root / "register" / bag_id / "poses.parquet", track)
    occ.save(root / "map" / bag_id / "occupancy.npz")
    return World(extract.parent, root / "register", root / "map", bag_id, occ, stamps)
