from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest
from scene_factory import (
    lidar_extrinsic,
    make_extract_folder,
    moving_sweep,
    odom_from_planar,
    planar_pose,
    ray_cast,
    structured_scene,
    tf_static_entries,
)
from scipy.spatial import cKDTree
from swerve_post import swerve_sweep

from pipeline.geometry.deskew import DESKEWED, RAW_NO_POSE, RAW_NO_TIME, DeskewCounts, Deskewer
from pipeline.geometry.register import RegisterConfig, register_bag
from pipeline.geometry.transforms import interpolate_poses, se3, se3_inverse
from pipeline.io.extracted import ExtractFolder

if TYPE_CHECKING:
    from pathlib import Path


def _mean_nn(a: np.ndarray, b: np.ndarray) -> float:
    d, _ = cKDTree(b).query(a)
    return float(np.mean(d))


def test_deskew_undoes_a_fast_turn_during_the_sweep(tmp_path: Path) -> None:
    boxes = structured_scene()
    ext = lidar_extrinsic()
    # 2 rad/s turn + 1 m/s forward: 11° and 0.1 m of motion within one 0.1 s sweep
    k_n, period = 20, 0.1
    t = np.linspace(0.0, 0.2, 101)
    xyyaw = np.stack([-6.0 + 1.0 * t, np.zeros_like(t), 2.0 * t], axis=1)
    stamps = 1_000_000_000 + np.round(t * 1e9).astype(np.int64)
    odom = odom_from_planar(stamps, xyyaw)
    slice_t = np.arange(k_n) * period / k_n
    poses = [planar_pose(-6.0 + ts, 0.0, 2.0 * ts) @ ext for ts in slice_t]
    pts, times = moving_sweep(poses, boxes, period=period)
    reference = ray_cast(poses[0], boxes, n_azimuth=2880)  # the static view from the start pose

    # round trip through an extract folder: the reader hands the times back per scan
    folder = make_extract_folder(tmp_path, [(int(stamps[0]), pts)], odom, None, t_offsets=[times])
    (scan,) = list(ExtractFolder(folder).iter_scans(with_time=True))
    assert scan.t_offset is not None
    np.testing.assert_allclose(scan.t_offset, times)
    assert next(iter(ExtractFolder(folder).iter_scans())).t_offset is None

    fixed = Deskewer.from_odom(odom).apply(scan.xyz, scan.t_offset, scan.stamp_ns, ext)
    before, after = _mean_nn(scan.xyz, reference), _mean_nn(fixed, reference)
    assert after < 0.5 * before
    assert after < 0.05


def test_deskew_puts_a_post_seen_during_a_2_rad_s_swerve_back_within_5_cm() -> None:
    sw = swerve_sweep(yaw_rate=2.0, post_range_m=10.0)
    assert len(sw.xyz) > 20
    deskewer = Deskewer.from_odom(sw.odom)
    fixed = deskewer.apply(sw.xyz, sw.t_offset, sw.stamp_ns, sw.t_base_lidar)
    err = np.linalg.norm(fixed - sw.truth, axis=1)
    raw_err = np.linalg.norm(sw.xyz - sw.truth, axis=1)
    print(f"post at 10 m, 2 rad/s: de-skewed max {err.max():.4f} m, raw min {raw_err.min():.3f} m")
    assert err.max() < 0.05
    assert raw_err.min() > 1.0  # the stamp pose alone smears the post by ~1.7 m
    assert deskewer.counts == DeskewCounts(deskewed=1)


def _rpy_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


@pytest.mark.parametrize(("track_hz", "time_ordered"), [(50.0, False), (400.0, True), (5.0, False)])
def test_deskew_moves_each_point_by_the_pose_interpolated_at_its_time(
    track_hz: float, time_ordered: bool
) -> None:
    """Same result as looking up every point's pose (linear + slerp) and composing it."""
    rng = np.random.default_rng(0)
    ts = np.arange(0.0, 2.0, 1.0 / track_hz)
    stamps = 1_000_000_000 + np.round(ts * 1e9).astype(np.int64)
    quat = _rpy_quat(0.04 * np.cos(5 * ts), 0.05 * np.sin(7 * ts), 2.0 * ts)
    pos = np.stack([np.cos(ts), np.sin(2 * ts), 0.1 * ts], axis=1)
    ext = se3(np.array([0.1, 0.0, 0.7]), _rpy_quat(np.array(0.02), np.array(-0.03), np.array(0.1)))
    xyz = rng.uniform(-20.0, 20.0, (5000, 3)).astype(np.float32)
    t = rng.uniform(-0.01, 0.1, 5000).astype(np.float32)
    if time_ordered:
        t = np.sort(t)
    stamp = int(stamps[len(stamps) // 2]) + 3_000_000
    target = se3(np.array([100.0, -50.0, 2.0]), _rpy_quat(*np.array([0.0, 0.0, 1.0])))

    lookup = interpolate_poses(stamps, pos, quat, stamp + np.round(t * 1e9).astype(np.int64))
    at = interpolate_poses(stamps, pos, quat, np.array([stamp]))
    t_stamp = se3(at.position[0], at.quat[0]) @ ext
    rel = se3_inverse(t_stamp) @ se3(lookup.position, lookup.quat) @ ext
    want = np.einsum("nij,nj->ni", rel[:, :3, :3], xyz.astype(np.float64)) + rel[:, :3, 3]

    deskewer = Deskewer(stamps, pos, quat)
    got, outcome = deskewer.deskew(xyz, t, stamp, ext)
    assert outcome == DESKEWED and got.dtype == np.float32
    np.testing.assert_allclose(got, want, atol=2e-4)
    moved = deskewer.apply(xyz, t, stamp, ext, target=target)
    np.testing.assert_allclose(moved, want @ target[:3, :3].T + target[:3, 3], atol=5e-4)


def test_scans_without_times_or_without_a_covering_pose_stay_raw_and_are_counted() -> None:
    sw = swerve_sweep()
    counts = DeskewCounts()
    deskewer = Deskewer.from_odom(sw.odom, counts)
    ext, stamp, pts, times = sw.t_base_lidar, sw.stamp_ns, sw.xyz, sw.t_offset
    assert deskewer.apply(pts, None, stamp, ext) is pts
    assert deskewer.apply(pts, times[:-1], stamp, ext) is pts  # not one time per point
    assert deskewer.apply(pts, np.zeros_like(times), stamp, ext) is pts
    late = int(sw.odom["stamp_ns"][-1]) - 50_000_000  # the sweep ends after the odometry
    assert deskewer.apply(pts, times, late, ext) is pts
    empty = np.zeros((0, 3), np.float32)
    assert deskewer.apply(empty, None, stamp, ext) is empty  # nothing to count
    assert counts == DeskewCounts(deskewed=0, raw_no_time=3, raw_no_pose=1)
    assert counts.raw == 4
    # a fallback with a target frame still moves the raw points by it
    target = se3(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    got, outcome = deskewer.deskew(pts, None, stamp, ext, target=target)
    assert outcome == RAW_NO_TIME
    np.testing.assert_allclose(got, pts + np.float32([1.0, 2.0, 3.0]), atol=1e-5)
    assert deskewer.deskew(pts, times, late, ext)[1] == RAW_NO_POSE


@pytest.mark.parametrize("with_times", [True, False])
def test_register_reports_deskewed_and_raw_scans(tmp_path: Path, with_times: bool) -> None:
    sweeps = [swerve_sweep(t_stamp_s=t0) for t0 in (0.5, 0.6, 0.7)]
    odom = sweeps[-1].odom
    folder = make_extract_folder(
        tmp_path / "extract",
        [(sw.stamp_ns, sw.xyz) for sw in sweeps],
        odom,
        tf_static_entries(),
        t_offsets=[sw.t_offset for sw in sweeps] if with_times else None,
    )
    report, _ = register_bag(ExtractFolder(folder), tmp_path / "reg", RegisterConfig(icp=False))
    expect = {"deskewed": 3, "raw_no_time": 0, "raw_no_pose": 0}
    if not with_times:
        expect = {"deskewed": 0, "raw_no_time": 3, "raw_no_pose": 0}
    assert report["deskew"] == expect
    assert report["scans_deskewed"] == expect["deskewed"]
