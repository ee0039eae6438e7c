"""Scan-to-local-map ICP (point-to-plane) and a bounded voxel map accumulator.

Everything that decides a pose is numpy/scipy, not Open3D. Open3D (0.20) runs on TBB
threads, which ``OMP_NUM_THREADS`` does not bound, and its ``registration_icp`` gave a
different transform and RMSE in the last bits from run to run on the same inputs (same
correspondences: its sums are reduced in a thread-dependent order). Each pose seeds the
next scan's ICP and thresholds decide acceptance and keyframes, so those bits grew into
poses apart by up to millimetres.
Here every reduction is a fixed-order numpy loop (``einsum`` without ``optimize``, so no
BLAS; ``bincount``; ``np.sum``) and every neighbour search an exact k-d tree query, so
one input gives one answer, bit for bit, at any thread count. Open3D keeps only per-point
work (normals: one PCA per point, no sums across points) and writing ``map.pcd``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from pipeline.geometry.transforms import rotation_angle, se3_compose, se3_inverse, transform_points

# Voxel keys pack three signed 21-bit cell indices into one int64 (±104 km at 0.1 m).
_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
_KEY_MASK = (1 << _KEY_BITS) - 1


@dataclass(frozen=True)
class IcpConfig:
    """Knobs of the ICP refinement (a sub-part of the register config)."""

    voxel_m: float
    max_correspondence_m: float
    max_iterations: int
    min_fitness: float
    max_rmse_m: float
    max_correction_m: float
    max_correction_deg: float
    local_map_keyframes: int
    keyframe_dist_m: float
    keyframe_angle_deg: float
    normal_radius_m: float
    normal_max_nn: int
    max_source_points: int
    min_range_m: float
    ground_share: float
    ground_below_m: float
    fuse_odometry: bool
    icp_sigma_m: float
    prior_sigma_m: float
    prior_sigma_deg: float


@dataclass(frozen=True)
class IcpResult:
    """The outcome of one scan's refinement.

    Attributes:
        pose: (4, 4) T_odom_lidar accepted for the scan.
        fitness: inlier fraction of the source points (NaN when ICP did not run).
        rmse: inlier RMSE in metres (NaN when ICP did not run).
        accepted: whether ``pose`` is the ICP result (else the initial guess).
    """

    pose: np.ndarray
    fitness: float
    rmse: float
    accepted: bool


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Voxel-grid downsampling (centroid per voxel) of (N, 3) points.

    The grid is Open3D's (``voxel_down_sample``: cells anchored half a voxel below the
    minimum); the centroids are summed in input order and come out sorted by cell, so
    the result does not depend on hash-map iteration order or threads.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.float64)
    origin = pts.min(axis=0) - 0.5 * voxel_m
    idx = np.floor((pts - origin) / voxel_m).astype(np.int64)
    dims = idx.max(axis=0) + 1
    keys = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    _, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(-1)
    count = np.bincount(inverse).astype(np.float64)
    sums = np.stack([np.bincount(inverse, weights=pts[:, k]) for k in range(3)], axis=1)
    return np.asarray(sums / count[:, None])


def estimate_normals(points: np.ndarray, radius_m: float, max_nn: int) -> np.ndarray:
    """Open3D's normals (M, 3): PCA of each point's ``max_nn`` nearest neighbours within
    ``radius_m``. Each normal is a function of its own neighbourhood only (a per-point
    parallel-for, no reduction across points), so threads do not change the values."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    return np.asarray(pcd.normals).copy()


@dataclass(frozen=True)
class IcpTarget:
    """A local map ready for point-to-plane ICP: points, normals, k-d tree."""

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree


@dataclass(frozen=True)
class IcpOutcome:
    """Open3D's ``RegistrationResult``: the transform, inlier share, RMSE, matches."""

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondence_set: np.ndarray  # (K, 2) int64 [source index, target index]


def point_to_plane_icp(
    src: np.ndarray,
    target: IcpTarget,
    max_correspondence_m: float,
    init: np.ndarray,
    max_iterations: int,
    relative_fitness: float = 1e-6,
    relative_rmse: float = 1e-6,
    threads: int = 1,
) -> IcpOutcome:
    """Open3D's ``registration_icp`` with ``TransformationEstimationPointToPlane``.

    Same loop and stopping rule: match each transformed source point to its nearest
    target point within ``max_correspondence_m``, solve the linearized point-to-plane
    step (J^T J x = -J^T r, x = [rx, ry, rz, tx, ty, tz], rotation Rz Ry Rx), stop when
    fitness and RMSE change less than the relative thresholds. Deterministic: the
    nearest-neighbour queries run in ``threads`` threads, each point's on its own.
    """
    n = src.shape[0]

    def match(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        moved = np.einsum("ij,nj->ni", t[:3, :3], src) + t[:3, 3]
        dist, nbr = target.tree.query(
            moved, k=1, distance_upper_bound=max_correspondence_m, workers=threads
        )
        ok = np.isfinite(dist)
        corr = np.stack([np.flatnonzero(ok), nbr[ok]], axis=1).astype(np.int64)
        k = corr.shape[0]
        rmse = float(np.sqrt(np.sum(dist[ok] ** 2) / k)) if k else 0.0
        return moved, corr, k / n if n else 0.0, rmse

    t = np.array(init, dtype=np.float64)
    moved, corr, fitness, rmse = match(t)
    for _ in range(max_iterations):
        t = _point_to_plane_step(moved, target, corr) @ t
        prev_fitness, prev_rmse = fitness, rmse
        moved, corr, fitness, rmse = match(t)
        if abs(prev_fitness - fitness) < relative_fitness and abs(prev_rmse - rmse) < relative_rmse:
            break
    return IcpOutcome(t, fitness, rmse, corr)


def _point_to_plane_step(moved: np.ndarray, target: IcpTarget, corr: np.ndarray) -> np.ndarray:
    """One Gauss-Newton update (4, 4) for the matched points (identity if unsolvable)."""
    if corr.shape[0] == 0:
        return np.eye(4)
    s = moved[corr[:, 0]]
    nrm = target.normals[corr[:, 1]]
    r = np.einsum("ij,ij->i", s - target.points[corr[:, 1]], nrm)
    jac = np.concatenate([np.cross(s, nrm), nrm], axis=1)
    jtj = np.einsum("ni,nj->ij", jac, jac)
    jtr = np.einsum("ni,n->i", jac, r)
    try:
        x = np.linalg.solve(jtj, -jtr)
    except np.linalg.LinAlgError:
        return np.eye(4)
    if not np.isfinite(x).all():
        return np.eye(4)
    out = np.eye(4)
    out[:3, :3] = _rot_z(x[2]) @ _rot_y(x[1]) @ _rot_x(x[0])
    out[:3, 3] = x[3:]
    return out


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class LocalMapIcp:
    """Registers each scan against a rolling window of recent keyframe scans.

    The window holds at most ``local_map_keyframes`` voxelized scans, so memory
    stays flat in the bag length; the target (with normals) is rebuilt only when
    a keyframe is added, which keeps the per-scan cost to one ICP call.

    A scan whose ICP was rejected is not added: its pose is only the odometry guess,
    and a misplaced keyframe would pull the next scans towards it. After
    ``RESTART_AFTER_REJECTED`` rejections in a row the window no longer describes
    where the robot is (it drove out of it, or the scene changed), so it restarts
    from the current scan at its guessed pose.
    """

    RESTART_AFTER_REJECTED = 5

    def __init__(self, cfg: IcpConfig, seed: int = 0, threads: int = 1) -> None:
        self.cfg = cfg
        self.threads = threads  # of the nearest-neighbour queries (the same result)
        self._frames: deque[np.ndarray] = deque(maxlen=cfg.local_map_keyframes)
        self._target: IcpTarget | None = None
        self._last_key: np.ndarray | None = None
        self._rejected_in_row = 0
        self.restarts = 0  # windows restarted after RESTART_AFTER_REJECTED rejections
        self._rng = np.random.default_rng(seed)

    def prepare(self, points: np.ndarray) -> np.ndarray:
        """Crop the robot's own returns and voxelize a scan (sensor frame)."""
        pts = np.asarray(points, dtype=np.float64)
        r2 = np.einsum("ij,ij->i", pts[:, :2], pts[:, :2])
        pts = pts[(r2 >= self.cfg.min_range_m**2) & np.isfinite(pts).all(axis=1)]
        return voxel_downsample(pts, self.cfg.voxel_m)

    def register(self, scan_vox: np.ndarray, guess: np.ndarray) -> IcpResult:
        """Refine ``guess`` (T_odom_lidar) for a prepared scan and add it to the window."""
        cfg = self.cfg
        result = IcpResult(guess, float("nan"), float("nan"), accepted=False)
        if self._target is not None and scan_vox.shape[0] > 0:
            src = scan_vox
            if src.shape[0] > cfg.max_source_points:
                src = src[self._subsample(src)]
            reg = point_to_plane_icp(
                src, self._target, cfg.max_correspondence_m, guess, cfg.max_iterations,
                threads=self.threads,
            )  # fmt: skip
            pose = reg.transformation
            if cfg.fuse_odometry:
                pose = self._fuse(src, guess, pose, reg.correspondence_set)
            delta = se3_compose(se3_inverse(guess), pose)
            plausible = (
                np.linalg.norm(delta[:3, 3]) <= cfg.max_correction_m
                and np.degrees(rotation_angle(delta[:3, :3])) <= cfg.max_correction_deg
            )
            ok = bool(
                reg.fitness >= cfg.min_fitness and reg.inlier_rmse <= cfg.max_rmse_m and plausible
            )
            result = IcpResult(
                pose if ok else guess, float(reg.fitness), float(reg.inlier_rmse), accepted=ok
            )
            if not ok:
                self._rejected_in_row += 1
                if self._rejected_in_row < self.RESTART_AFTER_REJECTED:
                    return result
                self._frames.clear()
                self._last_key = None
                self.restarts += 1
        self._rejected_in_row = 0
        self._maybe_add_keyframe(scan_vox, result.pose)
        return result

    def _fuse(
        self, src: np.ndarray, guess: np.ndarray, pose: np.ndarray, corr: np.ndarray
    ) -> np.ndarray:
        """Blend the ICP correction with the odometry guess by their information.

        The correction (a small world-frame motion about the sensor) is weighted by
        the point-to-plane information of the matched points against a prior from
        the odometry increment: well-constrained directions follow ICP, directions
        the scene leaves free (open ground, a long wall) keep the odometry.
        """
        cfg = self.cfg
        if corr.shape[0] < 6 or self._target is None:
            return pose
        normals = self._target.normals[corr[:, 1]]
        centre = pose[:3, 3]
        q = transform_points(pose, src[corr[:, 0]]) - centre
        jac = np.concatenate([np.cross(q, normals), normals], axis=1)  # d r / d (omega, t)
        # einsum (no BLAS): a fixed summation order, whatever the thread count
        info = np.einsum("ni,nj->ij", jac, jac) / cfg.icp_sigma_m**2
        prior = np.diag(
            [1.0 / np.radians(cfg.prior_sigma_deg) ** 2] * 3 + [1.0 / cfg.prior_sigma_m**2] * 3
        )
        d = se3_compose(pose, se3_inverse(guess))
        rot_d = d[:3, :3]
        omega = _log_so3(rot_d)
        t_about = rot_d @ centre + d[:3, 3] - centre
        fused = np.linalg.solve(info + prior, info @ np.concatenate([omega, t_about]))
        rot_f = _exp_so3(fused[:3])
        d_f = np.eye(4)
        d_f[:3, :3] = rot_f
        d_f[:3, 3] = centre + fused[3:] - rot_f @ centre
        return se3_compose(d_f, guess)

    def _subsample(self, src: np.ndarray) -> np.ndarray:
        """Indices of at most ``max_source_points`` points, ground capped at ``ground_share``.

        Ground returns dominate a scan but only pin height, roll and pitch; the
        structure above it is what fixes x, y and yaw, so it is kept first.
        """
        cfg = self.cfg
        budget = cfg.max_source_points
        low = np.flatnonzero(src[:, 2] < cfg.ground_below_m)
        high = np.flatnonzero(src[:, 2] >= cfg.ground_below_m)
        n_low = min(low.shape[0], max(int(cfg.ground_share * budget), budget - high.shape[0]))
        n_high = min(high.shape[0], budget - n_low)
        keep = np.concatenate(
            [
                self._rng.choice(low, n_low, replace=False),
                self._rng.choice(high, n_high, replace=False),
            ]
        )
        return np.sort(keep)

    def _maybe_add_keyframe(self, scan_vox: np.ndarray, pose: np.ndarray) -> None:
        if scan_vox.shape[0] == 0:
            return
        if self._last_key is not None:
            delta = se3_compose(se3_inverse(self._last_key), pose)
            moved = np.linalg.norm(delta[:3, 3]) >= self.cfg.keyframe_dist_m
            turned = np.degrees(rotation_angle(delta[:3, :3])) >= self.cfg.keyframe_angle_deg
            if not (moved or turned):
                return
        self._last_key = pose
        self._frames.append(transform_points(pose, scan_vox))
        merged = voxel_downsample(np.concatenate(list(self._frames)), self.cfg.voxel_m)
        normals = estimate_normals(merged, self.cfg.normal_radius_m, self.cfg.normal_max_nn)
        self._target = IcpTarget(merged, normals, cKDTree(merged))


def _log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (angles below pi)."""
    angle = float(rotation_angle(r))
    w: np.ndarray = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    if angle < 1e-9:
        return w
    return np.asarray(w * (angle / np.sin(angle)))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-12:
        return np.asarray(np.eye(3) + k)
    k /= angle
    return np.asarray(np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k))


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """int64 keys of the voxels holding (N, 3) points."""
    idx = np.floor(np.asarray(points, dtype=np.float64) / voxel_m).astype(np.int64) + _KEY_OFFSET
    idx &= _KEY_MASK
    return np.asarray((idx[:, 0] << (2 * _KEY_BITS)) | (idx[:, 1] << _KEY_BITS) | idx[:, 2])


class VoxelMap:
    """A voxelized point map that grows with the area covered, not the bag length.

    Each voxel keeps the first point that fell into it. New points are buffered
    and merged once the buffer is a fraction of the map, so merging is amortized.
    """

    def __init__(self, voxel_m: float, merge_fraction: float = 0.25) -> None:
        self.voxel_m = voxel_m
        self.merge_fraction = merge_fraction
        self._keys = np.zeros(0, dtype=np.int64)
        self._points = np.zeros((0, 3), dtype=np.float32)
        self._buf_keys: list[np.ndarray] = []
        self._buf_points: list[np.ndarray] = []
        self._buffered = 0

    def add(self, points: np.ndarray) -> None:
        """Add (N, 3) odom-frame points."""
        if points.shape[0] == 0:
            return
        keys = voxel_keys(points, self.voxel_m)
        keys, first = np.unique(keys, return_index=True)
        known = self._contains(keys)
        self._buf_keys.append(keys[~known])
        self._buf_points.append(np.asarray(points[first[~known]], dtype=np.float32))
        self._buffered += int((~known).sum())
        if self._buffered > max(self.merge_fraction * self._keys.shape[0], 50_000):
            self._merge()

    def _contains(self, keys: np.ndarray) -> np.ndarray:
        if self._keys.shape[0] == 0:
            return np.zeros(keys.shape[0], dtype=bool)
        pos = np.clip(np.searchsorted(self._keys, keys), 0, self._keys.shape[0] - 1)
        return np.asarray(self._keys[pos] == keys)

    def _merge(self) -> None:
        if not self._buf_keys:
            return
        keys = np.concatenate([self._keys, *self._buf_keys])
        points = np.concatenate([self._points, *self._buf_points])
        keys, first = np.unique(keys, return_index=True)  # earlier entries win
        self._keys, self._points = keys, points[first]
        self._buf_keys, self._buf_points, self._buffered = [], [], 0

    def points(self) -> np.ndarray:
        """All map points (M, 3) float32, one per voxel."""
        self._merge()
        return self._points

    def __len__(self) -> int:
        self._merge()
        return int(self._keys.shape[0])


def write_pcd(path_str: str, points: np.ndarray) -> None:
    """Write (N, 3) points as a binary PCD with Open3D."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    # Open3D picks the format from the suffix: keep ".pcd" on the path
    ok = o3d.io.write_point_cloud(path_str, pcd, write_ascii=False, compressed=False)  # type: ignore[arg-type]
    if not ok:
        raise OSError(f"{path_str}: Open3D could not write the point cloud")
