"""Anchors (one per LiDAR scan at ``lidar_hz``), their history and the expert's future path.

Rules (DESIGN §4): an anchor is a scan of the resampled sequence that has the
``scan_frames - 1`` earlier resampled scans within ``scan_history_s`` and
``vel_frames`` frames of odometry velocity at ``vel_hz`` ending at it. An anchor is
dropped, and counted under the first reason that applies, when

- ``scan_history``: the earlier frames are missing or too old;
- ``velocity_history``: odometry does not cover the velocity history;
- ``pose_gap``: one of its frames has no usable pose (source ``gap``, or not finite);
- ``odom_gap``: its history or its expert future spans an odometry gap longer than
  ``odom_gap_periods`` scan periods.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import MissingDataError

if TYPE_CHECKING:
    from pipeline.labelling.config import LabelConfig
    from pipeline.labelling.inputs import Poses

NS = 1_000_000_000


@dataclass
class Anchors:
    """Kept anchors (K of them) and the drop counts.

    Attributes:
        frames: (K, C_l) int64 scan indices, newest first.
        stamp_ns: (K,) anchor stamps (the newest frame's).
        pose: (K, 3) float64 anchor pose (x, y, yaw) in odom.
        z: (K,) float64 anchor base_link height in odom.
        vel_hist: (K, C_v, 2) float32 (v_x, w_z), newest last.
        expert: (K, H, 2) float64 expert waypoints in odom (NaN where none).
        expert_dt: (K, H) float64 seconds since the anchor (NaN where none).
        expert_jerk: (K,) float64 jerk of the driven path over the expert segment (NaN where
            none), m/s^3, from odometry resampled at ``expert_jerk_hz`` (DESIGN §5).
        candidates: anchors considered before dropping.
        dropped: reason -> count.
    """

    frames: np.ndarray
    stamp_ns: np.ndarray
    pose: np.ndarray
    z: np.ndarray
    vel_hist: np.ndarray
    expert: np.ndarray
    expert_dt: np.ndarray
    expert_jerk: np.ndarray
    candidates: int
    dropped: Counter[str] = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def subset(self, keep: np.ndarray) -> Anchors:
        return Anchors(
            self.frames[keep],
            self.stamp_ns[keep],
            self.pose[keep],
            self.z[keep],
            self.vel_hist[keep],
            self.expert[keep],
            self.expert_dt[keep],
            self.expert_jerk[keep],
            self.candidates,
            Counter(self.dropped),
        )


def resample_scans(stamps_ns: np.ndarray, usable: np.ndarray, hz: float) -> np.ndarray:
    """Indices of the usable scans nearest to a uniform ``hz`` time grid (sorted, unique).

    A grid time with no usable scan within half a period picks nothing, so gaps in
    the scans stay gaps in the anchor sequence.
    """
    idx = np.flatnonzero(usable)
    if len(idx) == 0:
        return idx
    t = stamps_ns[idx]
    period = NS / hz
    n = int((t[-1] - t[0]) // period) + 1
    grid = t[0] + np.arange(n) * period
    hi = np.clip(np.searchsorted(t, grid), 1, max(len(t) - 1, 1))
    lo = hi - 1
    if len(t) == 1:
        lo = hi = np.zeros(n, dtype=np.int64)
    near = np.where(np.abs(t[hi] - grid) < np.abs(t[lo] - grid), hi, lo)
    ok = np.abs(t[near] - grid) <= period / 2
    return np.asarray(np.unique(idx[near[ok]]), dtype=np.int64)


def odom_gaps(odom_stamps_ns: np.ndarray, max_gap_ns: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and end stamps of the spacings above ``max_gap_ns`` (sorted, disjoint)."""
    d = np.diff(odom_stamps_ns)
    big = np.flatnonzero(d > max_gap_ns)
    return odom_stamps_ns[big], odom_stamps_ns[big + 1]


def overlaps_gap(
    t0: np.ndarray, t1: np.ndarray, gap_start: np.ndarray, gap_end: np.ndarray
) -> np.ndarray:
    """Whether each window [t0, t1] intersects the open interval of any gap."""
    # gaps are disjoint and sorted: count those starting before t1 minus those ending before t0
    n = np.searchsorted(gap_start, t1, side="left") - np.searchsorted(gap_end, t0, side="right")
    return np.asarray(n > 0)


#: moves below this (m) from the last counted pose add no arc to the driven path
JITTER_M = 0.05


def _moving_poses(xy: np.ndarray, min_step_m: float) -> np.ndarray:
    """(T,) bool: the first pose, and each pose at least ``min_step_m`` from the last kept."""
    keep = np.zeros(len(xy), dtype=bool)
    if not len(xy):
        return keep
    keep[0] = True
    last = xy[0]
    for i in range(1, len(xy)):
        if (xy[i, 0] - last[0]) ** 2 + (xy[i, 1] - last[1]) ** 2 >= min_step_m**2:
            keep[i] = True
            last = xy[i]
    return keep


def expert_segments(
    stamps_ns: np.ndarray,
    xyz: np.ndarray,
    anchor_stamp_ns: np.ndarray,
    max_arc_m: float,
    horizon: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The driven path after each anchor, resampled by arc length.

    Args:
        stamps_ns: (T,) sorted stamps of the usable poses.
        xyz: (T, 3) their positions.
        anchor_stamp_ns: (K,) anchor stamps (each one of ``stamps_ns``).
        max_arc_m: arc length of the segment.
        horizon: waypoints.

    Returns:
        (K, H, 2) odom waypoints and (K, H) seconds since the anchor, NaN for anchors
        whose remaining path is shorter than ``max_arc_m``, and (K,) the stamp where
        each segment ends (the last pose stamp when there is no segment).
    """
    xy = xyz[:, :2]
    # a standing robot's pose jitter (ICP's centimetres) is not driving: arc counts only
    # moves of at least JITTER_M from the last counted pose, so that a stop does not
    # pile up arc (which bunched waypoints there and stretched the chords elsewhere)
    moved = _moving_poses(xy, JITTER_M)
    step = np.linalg.norm(np.diff(xy[moved], axis=0), axis=1)
    cum_moved = np.concatenate([[0.0], np.cumsum(step)])
    # every pose's arc: that of the last counted pose at or before it
    cum = cum_moved[np.cumsum(moved) - 1]
    cum_k = cum_moved
    xy_k, t_k = xy[moved], stamps_ns[moved].astype(np.float64)
    k = len(anchor_stamp_ns)
    rows = np.clip(np.searchsorted(stamps_ns, anchor_stamp_ns), 0, len(stamps_ns) - 1)
    s0 = cum[rows]
    has = cum[-1] - s0 >= max_arc_m
    s = s0[:, None] + max_arc_m * np.arange(1, horizon + 1)[None, :] / horizon
    flat = s.ravel()
    if len(cum_k) >= 2:
        wx = np.interp(flat, cum_k, xy_k[:, 0]).reshape(k, horizon)
        wy = np.interp(flat, cum_k, xy_k[:, 1]).reshape(k, horizon)
        wt = np.interp(flat, cum_k, t_k).reshape(k, horizon)
    else:
        wx = wy = wt = np.full((k, horizon), np.nan)
    wp = np.stack([wx, wy], axis=-1)
    dt = (wt - np.asarray(anchor_stamp_ns, dtype=np.float64)[:, None]) / NS
    wp[~has] = np.nan
    dt[~has] = np.nan
    end = np.where(has, wt[:, -1], float(stamps_ns[-1]))
    return wp, dt, end.astype(np.int64)


def driven_jerk(
    odom_stamps_ns: np.ndarray,
    odom_xy: np.ndarray,
    t0_ns: np.ndarray,
    t1_ns: np.ndarray,
    hz: float,
) -> np.ndarray:
    """Mean ||Δ³p||/dt³ of the driven path over each window [t0, t1], resampled at ``hz``.

    Odometry, not the registered poses: ICP's centimetre jitter alone would read as tens of
    m/s³ after a third difference at 10 Hz, while odometry is locally smooth and its drift
    is constant over a 15 m window. Waypoints resampled by arc length (1 m apart) cannot
    carry this: a swerve lasting one second falls between two of them.

    Returns:
        (K,) jerk in m/s³, NaN where a window holds fewer than 4 resampled points.
    """
    t = np.asarray(odom_stamps_ns, dtype=np.int64)
    out = np.full(len(t0_ns), np.nan)
    if len(t) < 4:
        return out
    step = round(NS / hz)
    grid = np.arange(t[0], t[-1] + 1, step, dtype=np.int64)
    tf, gf = t.astype(np.float64), grid.astype(np.float64)
    q = np.stack([np.interp(gf, tf, odom_xy[:, 0]), np.interp(gf, tf, odom_xy[:, 1])], axis=1)
    d3 = np.linalg.norm(np.diff(q, n=3, axis=0), axis=1) * hz**3  # at grid[3:]
    csum = np.concatenate([[0.0], np.cumsum(d3)])
    t_d3 = grid[3:]
    lo = np.searchsorted(t_d3, np.asarray(t0_ns, dtype=np.int64) + 3 * step, side="left")
    hi = np.searchsorted(t_d3, np.asarray(t1_ns, dtype=np.int64), side="right")
    ok = hi - lo >= 1
    out[ok] = (csum[hi[ok]] - csum[lo[ok]]) / (hi[ok] - lo[ok])
    return out


def select_anchors(
    where: str,
    scan_stamps_ns: np.ndarray,
    scan_n_points: np.ndarray,
    odom: dict[str, np.ndarray],
    poses: Poses,
    cfg: LabelConfig,
) -> Anchors:
    """Pick the anchors of one bag (rules in the module docstring).

    Args:
        where: the extract folder, for messages.
        scan_stamps_ns: (N,) scan stamps in file order.
        scan_n_points: (N,) points per scan.
        odom: odometry columns (``stamp_ns``, ``vx``, ``wz``), sorted by stamp.
        poses: registered poses.
        cfg: the label section.

    Raises:
        MissingDataError: every scan is empty, or the log is too short for any anchor.
    """
    stamps = np.asarray(scan_stamps_ns, dtype=np.int64)
    if len(stamps) == 0 or not (np.asarray(scan_n_points) > 0).any():
        raise MissingDataError(
            f"{where}: every scan is empty (no LiDAR points in {len(stamps)} scans); "
            "check the LiDAR topic ('drift-data extract --lidar-topic TOPIC')"
        )
    rows_all = poses.row_of_scan
    usable = (np.asarray(scan_n_points) > 0) & (rows_all >= 0)
    seq = resample_scans(stamps, usable, cfg.lidar_hz)
    c = cfg.scan_frames
    ot = np.asarray(odom["stamp_ns"], dtype=np.int64)
    hist_ns = round(cfg.vel_history_s * NS)
    need_s = max(cfg.scan_history_s, cfg.vel_history_s)
    scan_span = (stamps[seq[-1]] - stamps[seq[0]]) / NS if len(seq) else 0.0
    odom_span = (ot[-1] - ot[0]) / NS if len(ot) else 0.0
    too_short = (
        f"{where}: too short for any anchor ({scan_span:.2f} s of usable scans, "
        f"{odom_span:.2f} s of odometry); an anchor needs {c} scans at {cfg.lidar_hz:g} Hz "
        f"within {cfg.scan_history_s:g} s and {cfg.vel_history_s + 1 / cfg.vel_hz:g} s of "
        f"velocity history, so the log must hold at least {need_s + 1 / cfg.lidar_hz:.1f} s "
        "of scans with odometry and poses"
    )
    if len(seq) < c or len(ot) < 2:
        raise MissingDataError(too_short)
    frames = np.stack([seq[c - 1 - j : len(seq) - j] for j in range(c)], axis=1)  # newest first
    t_a = stamps[frames[:, 0]]
    dropped: Counter[str] = Counter()
    ok_scan = (t_a - stamps[frames[:, -1]]) <= cfg.scan_history_s * NS
    ok_vel = (ot[0] <= t_a - hist_ns) & (ot[-1] >= t_a)
    if not (ok_scan & ok_vel).any():
        raise MissingDataError(too_short)
    rows = rows_all[frames]
    pose_gap = ~poses.usable[rows].all(axis=1)
    track_t, track_xyz = poses.track()
    r_now = rows[:, 0]
    expert, expert_dt, t_end = expert_segments(
        track_t, track_xyz, poses.stamp_ns[r_now], cfg.max_arc_m, cfg.horizon
    )
    period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else NS / cfg.lidar_hz
    g0, g1 = odom_gaps(ot, cfg.odom_gap_periods * period)
    t_start = np.minimum(stamps[frames[:, -1]], t_a - hist_ns)
    gap = overlaps_gap(t_start, t_end, g0, g1)
    reason = np.full(len(t_a), "", dtype=object)
    for name, bad in (
        ("scan_history", ~ok_scan),
        ("velocity_history", ~ok_vel),
        ("pose_gap", pose_gap),
        ("odom_gap", gap),
    ):
        fresh = bad & (reason == "")
        reason[fresh] = name
        if fresh.any():
            dropped[name] += int(fresh.sum())
    keep = reason == ""
    tq = (
        t_a[keep, None]
        - hist_ns
        + np.round(np.arange(cfg.vel_frames) * NS / cfg.vel_hz).astype(np.int64)[None, :]
    )
    tq = tq.astype(np.float64)
    otf = ot.astype(np.float64)
    vel = np.stack(
        [
            np.interp(tq.ravel(), otf, np.asarray(odom["vx"], dtype=np.float64)),
            np.interp(tq.ravel(), otf, np.asarray(odom["wz"], dtype=np.float64)),
        ],
        axis=-1,
    ).reshape(-1, cfg.vel_frames, 2)
    jerk = driven_jerk(
        ot,
        np.stack([odom["x"], odom["y"]], axis=1).astype(np.float64),
        t_a[keep],
        t_end[keep],
        cfg.expert_jerk_hz,
    )
    jerk[~np.isfinite(expert[keep]).all(axis=(1, 2))] = np.nan
    r0 = rows[keep, 0]
    pose = np.stack([poses.xyz[r0, 0], poses.xyz[r0, 1], poses.yaw[r0]], axis=1)
    return Anchors(
        frames=frames[keep].astype(np.int64),
        stamp_ns=t_a[keep],
        pose=pose,
        z=poses.xyz[r0, 2].copy(),
        vel_hist=vel.astype(np.float32),
        expert=expert[keep],
        expert_dt=expert_dt[keep],
        expert_jerk=jerk,
        candidates=len(t_a),
        dropped=dropped,
    )
