"""Planner inputs from an extract folder (``extract/<bag_id>/``), for ``drift plan --extract``.

Read with pyarrow directly (``drift`` does not import the pipeline's bag I/O). Per anchor
(scans resampled to ``lidar_hz``), in the anchor's local frame (base_link on the ground
plane, yaw only):

- the last ``frames`` scans moved with the odometry poses and the static lidar→base_link
  transform, merged, cropped to ``crop_radius_m`` and voxel-downsampled at ``voxel_m``;
- ``vel_hist``: (v_x, ω_z) at 10 Hz over the last second, newest last;
- the "ground truth" is the robot's own driven path over the next ``horizon_m`` of arc
  (there is no A* label without a map), resampled to 16 waypoints by arc length; the
  goal is its last waypoint.

Poses come from odometry alone (no ICP refinement), so the merged cloud smears where
odometry drifts; it is a viewer aid, not a training input.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from drift.data import DataConfig, scene_arrays
from drift.errors import DataError, DataNotFoundError
from drift.models.base import HORIZON, VEL_FRAMES

VEL_HZ = 10.0


@dataclass
class ExtractSampleConfig:
    """How anchors of an extract folder become planner inputs.

    Attributes:
        lidar_hz: anchor rate (the paper's 3 Hz LiDAR).
        frames: scans merged per anchor (C_l).
        crop_radius_m: cloud crop around the robot.
        voxel_m: voxel downsampling of the merged cloud.
        horizon_m: arc length of the driven path used as the reference plan.
        min_path_m: anchors whose remaining driven path is shorter are skipped.
        max_anchors: at most this many anchors (evenly spread over the log).
    """

    lidar_hz: float = 3.0
    frames: int = 3
    crop_radius_m: float = 30.0
    voxel_m: float = 0.1
    horizon_m: float = 15.0
    min_path_m: float = 1.0
    max_anchors: int = 50


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _extrinsic(folder: Path, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """lidar→base_link rotation and translation (identity when tf_static lacks the frame)."""
    path = folder / "tf_static.json"
    items = json.loads(path.read_text()) if path.is_file() else []
    for tf in items:
        if str(tf.get("child", "")).lstrip("/") == frame.lstrip("/"):
            return _quat_to_matrix(np.asarray(tf["rotation"])), np.asarray(tf["translation"])
    return np.eye(3), np.zeros(3)


def _flat(col: Any) -> tuple[np.ndarray, np.ndarray]:
    arr = col.combine_chunks()
    return arr.values.to_numpy(zero_copy_only=False), arr.offsets.to_numpy()


def _voxel(points: np.ndarray, frame: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per voxel (the newest scan's first point wins)."""
    order = np.argsort(frame, kind="stable")
    pts, fr = points[order], frame[order]
    keys = np.floor(pts / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    first.sort()
    return pts[first], fr[first]


def _resample(path: np.ndarray, m: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, s[-1], m + 1)[1:]
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], axis=1)


def samples_from_extract(
    folder: Path, cfg: ExtractSampleConfig | None = None, data: DataConfig | None = None
) -> list[dict[str, Any]]:
    """Rows in the form of :class:`drift.data.ShardDataset` items for one extract folder.

    ``data`` gives the point cap (the checkpoint's) and the obstacle band.
    """
    cfg = cfg or ExtractSampleConfig()
    data = data or DataConfig()
    folder = Path(folder)
    scans_path, odom_path = folder / "scans.parquet", folder / "odom.parquet"
    if not scans_path.is_file():
        raise DataNotFoundError(
            f"{folder}: no scans.parquet; pass an extract/<bag_id>/ folder "
            "from 'drift-data extract'"
        )
    if not odom_path.is_file():
        raise DataError(
            f"{folder}: no odom.parquet, so anchors have no motion; re-extract with odometry"
        )
    scans = pq.read_table(scans_path, columns=["stamp_ns", "frame_id", "x", "y", "z"])
    odom = pq.read_table(
        odom_path, columns=["stamp_ns", "x", "y", "qx", "qy", "qz", "qw", "vx", "wz"]
    )
    o = {c: odom.column(c).to_numpy() for c in odom.column_names}
    if len(o["stamp_ns"]) < 2 or scans.num_rows == 0:
        raise DataError(f"{folder}: needs at least two odometry poses and one scan")
    ot = (o["stamp_ns"] - o["stamp_ns"][0]) * 1e-9
    yaw = np.unwrap(
        np.arctan2(
            2 * (o["qw"] * o["qz"] + o["qx"] * o["qy"]), 1 - 2 * (o["qy"] ** 2 + o["qz"] ** 2)
        )
    )
    st = scans.column("stamp_ns").to_numpy()
    t_scan = (st - o["stamp_ns"][0]) * 1e-9
    xs, off = _flat(scans.column("x"))
    ys, _ = _flat(scans.column("y"))
    zs, _ = _flat(scans.column("z"))
    frame_id = str(scans.column("frame_id")[0].as_py() or "")
    rot, trans = _extrinsic(folder, frame_id)

    def pose(t: float) -> tuple[float, float, float]:
        return (
            float(np.interp(t, ot, o["x"])),
            float(np.interp(t, ot, o["y"])),
            float(np.interp(t, ot, yaw)),
        )

    # scans at the anchor rate: keep a scan once 1/lidar_hz has passed since the last kept
    kept: list[int] = []
    for i, t in enumerate(t_scan):
        if not kept or t - t_scan[kept[-1]] >= 1.0 / cfg.lidar_hz - 1e-3:
            kept.append(i)
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(o["x"]), np.diff(o["y"])))])
    cands = []
    for j in range(cfg.frames - 1, len(kept)):
        t = t_scan[kept[j]]
        if t < (VEL_FRAMES - 1) / VEL_HZ or t > ot[-1]:
            continue
        s0 = np.interp(t, ot, dist)
        if dist[-1] - s0 >= cfg.min_path_m:
            cands.append(j)
    if not cands:
        raise DataError(
            f"{folder}: no anchor has {cfg.frames} scans, 1 s of velocity history and "
            f">= {cfg.min_path_m} m of driven path after it"
        )
    pick = np.unique(
        np.linspace(0, len(cands) - 1, min(cfg.max_anchors, len(cands))).round().astype(int)
    )
    rows = []
    for j in (cands[k] for k in pick):
        t = t_scan[kept[j]]
        ax, ay, ayaw = pose(t)
        c, s = np.cos(-ayaw), np.sin(-ayaw)
        to_local = np.array([[c, -s], [s, c]])
        pts_all, frames = [], []
        for f in range(cfg.frames):
            i = kept[j - f]
            p = np.stack(
                [xs[off[i] : off[i + 1]], ys[off[i] : off[i + 1]], zs[off[i] : off[i + 1]]], 1
            )
            p = p.astype(np.float64) @ rot.T + trans
            bx, by, byaw = pose(t_scan[i])
            cb, sb = np.cos(byaw), np.sin(byaw)
            world = np.stack(
                [bx + cb * p[:, 0] - sb * p[:, 1], by + sb * p[:, 0] + cb * p[:, 1]], 1
            )
            local = (world - [ax, ay]) @ to_local.T
            pts_all.append(np.concatenate([local, p[:, 2:3]], 1))
            frames.append(np.full(len(p), f, dtype=np.uint8))
        pts = np.concatenate(pts_all)
        fr = np.concatenate(frames)
        keep = np.hypot(pts[:, 0], pts[:, 1]) <= cfg.crop_radius_m
        pts, fr = _voxel(pts[keep], fr[keep], cfg.voxel_m)
        s0 = np.interp(t, ot, dist)
        ahead = (dist > s0) & (dist <= s0 + cfg.horizon_m)
        path = np.vstack([[ax, ay], np.stack([o["x"][ahead], o["y"][ahead]], 1)])
        traj = _resample((path - [ax, ay]) @ to_local.T, HORIZON).astype(np.float32)
        vt = t - np.arange(VEL_FRAMES - 1, -1, -1) / VEL_HZ
        vel = np.stack([np.interp(vt, ot, o["vx"]), np.interp(vt, ot, o["wz"])], 1)
        stamp = int(st[kept[j]])
        sid = f"{folder.name}-{stamp}"
        rows.append(
            {
                "sample_id": sid,
                "stamp_ns": stamp,
                **scene_arrays(pts, fr, sid, data),
                "vel_hist": vel.astype(np.float32),
                "goal": traj[-1],
                "goal_far": traj[-1],
                "traj": traj,
                "challenge": False,
                # the anchor in the log's odom frame (drift plan writes it as a TF)
                "anchor_pose": np.array([ax, ay, ayaw], dtype=np.float64),
            }
        )
    return rows
