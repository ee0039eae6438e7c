from __future__ import annotations

import numpy as np
from scene_factory import (
    lidar_extrinsic,
    make_extract_folder,
    moving_sweep,
    odom_from_planar,
    planar_pose,
    ray_cast,
    structured_scene,
)
from scipy.spatial import cKDTree

from pipeline.geometry.deskew import Deskewer
from pipeline.io.extracted import ExtractFolder


def _mean_nn(a: np.ndarray, b: np.ndarray) -> float:
    d, _ = cKDTree(b).query(a)
    return float(np.mean(d))


def test_deskew_undoes_a_fast_turn_during_the_sweep(tmp_path) -> None:  # type: ignore[no-untyped-def]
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

    fixed = Deskewer(odom, bins=k_n).apply(scan.xyz, scan.t_offset, scan.stamp_ns, ext)
    before, after = _mean_nn(scan.xyz, reference), _mean_nn(fixed, reference)
    assert after < 0.5 * before
    assert after < 0.05
    # no timing, or no motion information: points pass through unchanged
    assert Deskewer(odom, 10).apply(pts, None, int(stamps[0]), ext) is pts
    late = int(stamps[-1]) + 10**9
    np.testing.assert_array_equal(Deskewer(odom, 10).apply(pts, times, late, ext), pts)
