"""Scan-to-local-map ICP (Open3D, point-to-plane) and a bounded voxel map accumulator."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from pipeline.geometry.transforms import rotation_angle, se3_compose, se3_inverse, transform_points

_REG = o3d.pipelines.registration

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
    """Open3D voxel-grid downsampling (centroid per voxel) of (N, 3) points."""
    if points.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(pcd.voxel_down_sample(voxel_m).points)


class LocalMapIcp:
    """Registers each scan against a rolling window of recent keyframe scans.

    The window holds at most ``local_map_keyframes`` voxelized scans, so memory
    stays flat in the bag length; the target (with normals) is rebuilt only when
    a keyframe is added, which keeps the per-scan cost to one ICP call.
    """

    def __init__(self, cfg: IcpConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self._frames: deque[np.ndarray] = deque(maxlen=cfg.local_map_keyframes)
        self._target: o3d.geometry.PointCloud | None = None
        self._last_key: np.ndarray | None = None
        self._rng = np.random.default_rng(seed)
        self._criteria = _REG.ICPConvergenceCriteria(
            relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg.max_iterations
        )
        self._estimation = _REG.TransformationEstimationPointToPlane()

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
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
            reg = _REG.registration_icp(
                source,
                self._target,
                cfg.max_correspondence_m,
                guess,
                self._estimation,
                self._criteria,
            )
            pose = np.asarray(reg.transformation)
            if cfg.fuse_odometry:
                pose = self._fuse(src, guess, pose, np.asarray(reg.correspondence_set))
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
        normals = np.asarray(self._target.normals)[corr[:, 1]]
        centre = pose[:3, 3]
        q = transform_points(pose, src[corr[:, 0]]) - centre
        jac = np.concatenate([np.cross(q, normals), normals], axis=1)  # d r / d (omega, t)
        info = jac.T @ jac / cfg.icp_sigma_m**2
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
        target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(merged))
        target.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=self.cfg.normal_radius_m, max_nn=self.cfg.normal_max_nn
            )
        )
        self._target = target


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
