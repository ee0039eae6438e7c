"""Loop closure for registration: revisits checked by ICP, and a planar pose graph.

Scan-to-local-map ICP (:mod:`.registration`) drifts on a long drive: each scan is only
matched against the last few keyframes, so coming back to a place does not bring the
robot back to where it was. Here, after the sequential pass:

1. **Keyframes** every ``keyframe_dist_m`` of travel (or ``keyframe_angle_deg`` of turn),
   each with its voxelized scan in the LiDAR frame and its registered pose.
2. **Candidates**: for each keyframe, the nearest earlier keyframe within
   ``search_radius_m`` in the current estimate and at least ``min_gap_s`` earlier.
3. **Check**: point-to-plane ICP of the keyframe's scan onto a submap of the candidate
   and its neighbours, coarse to fine. Accepted only with enough inliers, a low RMSE and
   a correction no larger than ``max_correction_m``.
4. **Pose graph** over the keyframes in SE(2) (x, y, yaw; planar odometry observes no
   more): an edge between successive keyframes from the sequential registration, one
   per accepted loop, Gauss-Newton with the first keyframe fixed. Loops whose residual
   stays above ``max_loop_chi2`` after a solve are dropped and the graph solved again.
5. **Corrections**: each scan's pose moves by the planar correction of its keyframes,
   interpolated in time between the two that bracket it.

Everything is numpy/scipy with a fixed order of operations, so the same inputs give the
same poses (the stage's byte-identity rule); normals come from Open3D as in the ICP.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from pipeline.geometry.registration import (
    IcpTarget,
    estimate_normals,
    point_to_plane_icp,
    voxel_downsample,
)
from pipeline.geometry.transforms import se3_compose, se3_inverse


@dataclass(frozen=True)
class LoopConfig:
    """params.yaml ``register.loops`` (off unless ``enabled``).

    Attributes:
        enabled: run loop closure after the sequential registration.
        keyframe_dist_m: travel between two loop keyframes.
        keyframe_angle_deg: turn between two loop keyframes.
        voxel_m: voxel of the keyframe scans.
        max_range_m: keyframe points further than this from the sensor are dropped.
        search_radius_m: candidates lie within this (current estimate, xy).
        min_gap_s: a candidate is at least this much earlier (else it is odometry).
        submap_neighbours: keyframes on each side of the candidate in its submap.
        correspondence_m: ICP inlier distances, coarse to fine.
        max_iterations: ICP iterations per level.
        max_source_points: keyframe points used as ICP source (every k-th).
        min_fitness: accepted loops have at least this inlier share (finest level).
        max_rmse_m: and at most this inlier RMSE (the finest level's matches of 0.3 m
            voxels give 0.12-0.15 m when aligned).
        max_correction_m: and move the candidate's relative pose at most this much.
        odom_sigma_m: odometry edge translation noise per metre travelled.
        odom_sigma_deg: odometry edge rotation noise per metre travelled.
        loop_sigma_m: loop edge translation noise.
        loop_sigma_deg: loop edge rotation noise.
        max_loop_chi2: a loop whose squared whitened residual stays above this is dropped.
        iterations: Gauss-Newton iterations per solve.
    """

    enabled: bool = False
    keyframe_dist_m: float = 2.0
    keyframe_angle_deg: float = 30.0
    voxel_m: float = 0.3
    max_range_m: float = 25.0
    search_radius_m: float = 6.0
    min_gap_s: float = 30.0
    submap_neighbours: int = 2
    correspondence_m: tuple[float, ...] = (2.0, 1.0, 0.5, 0.3)
    max_iterations: int = 15
    max_source_points: int = 4000
    min_fitness: float = 0.6
    max_rmse_m: float = 0.16
    max_correction_m: float = 4.0
    odom_sigma_m: float = 0.02
    odom_sigma_deg: float = 0.3
    loop_sigma_m: float = 0.05
    loop_sigma_deg: float = 0.5
    max_loop_chi2: float = 25.0
    iterations: int = 10


@dataclass
class Keyframes:
    """The keyframes collected during the sequential pass."""

    cfg: LoopConfig
    scan_index: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    pose: list[np.ndarray] = field(default_factory=list)  # T_odom_lidar (4, 4)
    cloud: list[np.ndarray] = field(default_factory=list)  # voxelized, LiDAR frame

    def offer(self, index: int, stamp_ns: int, lidar_pose: np.ndarray, xyz: np.ndarray) -> None:
        """Keep this scan as a keyframe if the robot moved or turned enough since the last."""
        cfg = self.cfg
        if self.pose:
            delta = se3_compose(se3_inverse(self.pose[-1]), lidar_pose)
            moved = float(np.linalg.norm(delta[:2, 3]))
            turned = abs(float(np.degrees(np.arctan2(delta[1, 0], delta[0, 0]))))
            if moved < cfg.keyframe_dist_m and turned < cfg.keyframe_angle_deg:
                return
        pts = np.asarray(xyz, dtype=np.float64)
        r2 = np.einsum("ij,ij->i", pts[:, :2], pts[:, :2])
        pts = pts[(r2 <= cfg.max_range_m**2) & np.isfinite(pts).all(axis=1)]
        self.scan_index.append(int(index))
        self.stamp_ns.append(int(stamp_ns))
        self.pose.append(np.array(lidar_pose, dtype=np.float64))
        self.cloud.append(voxel_downsample(pts, cfg.voxel_m))


def _se2(t: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of a (4, 4) pose."""
    return np.array([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])


def _wrap(a: np.ndarray | float) -> Any:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _relative(xi: np.ndarray, xj: np.ndarray) -> np.ndarray:
    """SE(2) of node j in node i's frame."""
    c, s = np.cos(xi[2]), np.sin(xi[2])
    d = xj[:2] - xi[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], _wrap(xj[2] - xi[2])])


def _submap(kf: Keyframes, i: int) -> IcpTarget | None:
    """Keyframe i's neighbours' scans in keyframe i's LiDAR frame, with normals."""
    cfg = kf.cfg
    lo, hi = max(0, i - cfg.submap_neighbours), min(len(kf.pose), i + cfg.submap_neighbours + 1)
    inv = se3_inverse(kf.pose[i])
    parts = []
    for k in range(lo, hi):
        t = se3_compose(inv, kf.pose[k])
        parts.append(kf.cloud[k] @ t[:3, :3].T + t[:3, 3])
    pts = voxel_downsample(np.concatenate(parts), cfg.voxel_m)
    if pts.shape[0] < 50:
        return None
    normals = estimate_normals(pts, radius_m=3.0 * cfg.voxel_m, max_nn=20)
    return IcpTarget(pts, normals, cKDTree(pts))


def _check_loop(kf: Keyframes, i: int, j: int, threads: int) -> dict[str, Any] | None:
    """ICP of keyframe j onto keyframe i's submap: the measured SE(2) of j in i, or None."""
    cfg = kf.cfg
    target = _submap(kf, i)
    src = kf.cloud[j]
    if target is None or src.shape[0] < 50:
        return None
    if src.shape[0] > cfg.max_source_points:
        src = src[:: int(np.ceil(src.shape[0] / cfg.max_source_points))]
    guess = se3_compose(se3_inverse(kf.pose[i]), kf.pose[j])
    t = guess
    outcome = None
    for corr in cfg.correspondence_m:
        outcome = point_to_plane_icp(src, target, corr, t, cfg.max_iterations, threads=threads)
        t = outcome.transformation
    assert outcome is not None
    shift = float(np.linalg.norm(se3_compose(se3_inverse(guess), t)[:2, 3]))
    ok = (
        outcome.fitness >= cfg.min_fitness
        and outcome.inlier_rmse <= cfg.max_rmse_m
        and shift <= cfg.max_correction_m
    )
    if not ok:
        return None
    return {
        "i": i, "j": j, "z": _se2(t), "fitness": float(outcome.fitness),
        "rmse_m": float(outcome.inlier_rmse), "shift_m": shift,
    }  # fmt: skip


def _candidates(kf: Keyframes) -> list[tuple[int, int]]:
    cfg = kf.cfg
    xy = np.array([p[:2, 3] for p in kf.pose])
    stamps = np.array(kf.stamp_ns, dtype=np.int64)
    gap_ns = int(cfg.min_gap_s * 1e9)
    out = []
    for j in range(len(xy)):
        older = np.flatnonzero(stamps <= stamps[j] - gap_ns)
        if older.size == 0:
            continue
        d = np.linalg.norm(xy[older] - xy[j], axis=1)
        k = int(np.argmin(d))
        if d[k] <= cfg.search_radius_m:
            out.append((int(older[k]), j))
    return out


def _solve(
    x0: np.ndarray, edges: list[tuple[int, int, np.ndarray, np.ndarray]], iterations: int
) -> np.ndarray:
    """Gauss-Newton on SE(2) nodes; node 0 fixed. Edges: (i, j, z_ij, sqrt-information)."""
    x = x0.copy()
    n = x.shape[0]
    for _ in range(iterations):
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        b = np.zeros(3 * n)
        for i, j, z, sq in edges:
            e = _relative(x[i], x[j]) - z
            e[2] = _wrap(e[2])
            ci, si = np.cos(x[i, 2]), np.sin(x[i, 2])
            rt = np.array([[ci, si], [-si, ci]])  # R_i^T
            d = x[j, :2] - x[i, :2]
            a = np.zeros((3, 3))
            a[:2, :2] = -rt
            a[:2, 2] = np.array([-si * d[0] + ci * d[1], -ci * d[0] - si * d[1]])
            a[2, 2] = -1.0
            bj = np.zeros((3, 3))
            bj[:2, :2] = rt
            bj[2, 2] = 1.0
            w = sq.T @ sq
            for (p, jp), (q, jq) in (
                ((i, a), (i, a)),
                ((i, a), (j, bj)),
                ((j, bj), (i, a)),
                ((j, bj), (j, bj)),
            ):
                blk = jp.T @ w @ jq
                r, c = np.meshgrid(np.arange(3 * p, 3 * p + 3), np.arange(3 * q, 3 * q + 3),
                                   indexing="ij")  # fmt: skip
                rows.append(r.ravel())
                cols.append(c.ravel())
                vals.append(blk.ravel())
            b[3 * i : 3 * i + 3] -= a.T @ w @ e
            b[3 * j : 3 * j + 3] -= bj.T @ w @ e
        # the first node is fixed by a stiff prior
        rows.append(np.arange(3))
        cols.append(np.arange(3))
        vals.append(np.full(3, 1e12))
        ij = (np.concatenate(rows), np.concatenate(cols))
        h = coo_matrix((np.concatenate(vals), ij), shape=(3 * n, 3 * n)).tocsc()
        dx = np.asarray(spsolve(h, b)).reshape(n, 3)
        x = x + dx
        x[:, 2] = _wrap(x[:, 2])
        if float(np.abs(dx).max()) < 1e-6:
            break
    return x


def _whiten(sigma_m: float, sigma_deg: float) -> np.ndarray:
    return np.diag([1.0 / sigma_m, 1.0 / sigma_m, 1.0 / np.radians(sigma_deg)])


def close_loops(kf: Keyframes, threads: int = 1) -> tuple[np.ndarray, dict[str, Any]]:
    """Planar corrections (K, 3) (dx, dy, dyaw of each keyframe, in the odom frame,
    applied about the origin) and a report of the loops tried, accepted and kept."""
    cfg = kf.cfg
    k = len(kf.pose)
    x0 = np.array([_se2(p) for p in kf.pose]) if k else np.zeros((0, 3))
    report: dict[str, Any] = {"keyframes": k, "candidates": 0, "accepted": 0, "kept": 0}
    if k < 3:
        return np.zeros((k, 3)), report
    cands = _candidates(kf)
    report["candidates"] = len(cands)
    loops = [lp for i, j in cands if (lp := _check_loop(kf, i, j, threads)) is not None]
    report["accepted"] = len(loops)
    edges = []
    for i in range(k - 1):
        z = _relative(x0[i], x0[i + 1])
        dist = max(float(np.linalg.norm(z[:2])), 0.1)
        edges.append((i, i + 1, z, _whiten(cfg.odom_sigma_m * dist, cfg.odom_sigma_deg * dist)))
    loop_w = _whiten(cfg.loop_sigma_m, cfg.loop_sigma_deg)
    x = x0
    kept = list(loops)
    for _ in range(3):
        if not kept:
            x = x0
            break
        x = _solve(x0, edges + [(lp["i"], lp["j"], lp["z"], loop_w) for lp in kept], cfg.iterations)
        chi2 = []
        for lp in kept:
            e = _relative(x[lp["i"]], x[lp["j"]]) - lp["z"]
            e[2] = _wrap(e[2])
            chi2.append(float(np.sum((loop_w @ e) ** 2)))
        good = [lp for lp, c in zip(kept, chi2, strict=True) if c <= cfg.max_loop_chi2]
        if len(good) == len(kept):
            break
        kept = good
    report["kept"] = len(kept)
    report["max_keyframe_shift_m"] = float(np.linalg.norm(x[:, :2] - x0[:, :2], axis=1).max())
    # correction C_k with C_k ∘ X_old = X_new, as (tx, ty, yaw) about the origin
    dyaw = _wrap(x[:, 2] - x0[:, 2])
    c, s = np.cos(dyaw), np.sin(dyaw)
    rx = c * x0[:, 0] - s * x0[:, 1]
    ry = s * x0[:, 0] + c * x0[:, 1]
    corr = np.stack([x[:, 0] - rx, x[:, 1] - ry, dyaw], axis=1)
    return corr, report


def apply_corrections(
    stamps_ns: np.ndarray,
    position: np.ndarray,
    quat: np.ndarray,
    kf_stamps_ns: np.ndarray,
    corr: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Move every scan pose (base_link in odom; NaN rows stay NaN) by the keyframes'
    planar corrections, interpolated in time (held before the first and after the last)."""
    t = np.asarray(stamps_ns, dtype=np.float64)
    kt = np.asarray(kf_stamps_ns, dtype=np.float64)
    yaw = np.interp(t, kt, np.unwrap(corr[:, 2]))
    tx = np.interp(t, kt, corr[:, 0])
    ty = np.interp(t, kt, corr[:, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    pos = position.copy()
    pos[:, 0] = c * position[:, 0] - s * position[:, 1] + tx
    pos[:, 1] = s * position[:, 0] + c * position[:, 1] + ty
    # q_new = q_z(yaw) ⊗ q (x, y, z, w)
    hz, hw = np.sin(yaw / 2), np.cos(yaw / 2)
    qx, qy, qz, qw = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    q = np.stack(
        [hw * qx - hz * qy, hw * qy + hz * qx, hw * qz + hz * qw, hw * qw - hz * qz], axis=1
    )
    return pos, q
