"""Sample clouds are de-skewed: a post seen during a 2 rad/s swerve stays where it stands."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

# the scene helpers live beside the geometry tests (folders are not packages)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

from scene_factory import make_extract_folder, tf_static_entries
from swerve_post import SwerveSweep, swerve_sweep

from pipeline.geometry.deskew import DeskewCounts
from pipeline.geometry.transforms import quat_from_yaw
from pipeline.io.extracted import ExtractFolder
from pipeline.labelling.clouds import iter_sample_clouds, to_local
from pipeline.labelling.inputs import Poses


def _folder_and_poses(
    root: Path, sweeps: list[SwerveSweep], with_times: bool = True
) -> tuple[ExtractFolder, Poses]:
    folder = make_extract_folder(
        root,
        [(sw.stamp_ns, sw.xyz) for sw in sweeps],
        sweeps[-1].odom,
        tf_static_entries(),
        t_offsets=[sw.t_offset for sw in sweeps] if with_times else None,
    )
    # registered poses = the true poses at the stamps
    pose = np.stack([sw.pose for sw in sweeps])
    n = len(sweeps)
    poses = Poses(
        row_of_scan=np.arange(n),
        stamp_ns=np.array([sw.stamp_ns for sw in sweeps], dtype=np.int64),
        xyz=np.column_stack([pose[:, :2], np.zeros(n)]),
        quat=quat_from_yaw(pose[:, 2]),
        yaw=pose[:, 2],
        usable=np.ones(n, dtype=bool),
    )
    return ExtractFolder(folder), poses


def _post_surface_error(xyz: np.ndarray, sw: SwerveSweep) -> np.ndarray:
    """Horizontal distance of local cloud points from the post's true surface."""
    axis = to_local(np.array([[*sw.post_xy, 0.0]]), np.array([*sw.pose[:2], 0.0]), sw.pose[2])[0]
    return np.abs(np.hypot(xyz[:, 0] - axis[0], xyz[:, 1] - axis[1]) - sw.post_radius)


def test_sample_cloud_of_a_swerve_keeps_the_post_within_5_cm(tmp_path: Path) -> None:
    sw = swerve_sweep(yaw_rate=2.0, post_range_m=10.0)
    folder, poses = _folder_and_poses(tmp_path, [sw])
    frames = np.array([[0]])
    counts = DeskewCounts()
    ((_, fixed, fidx),) = list(
        iter_sample_clouds(folder, poses, frames, 30.0, 0.1, deskew_counts=counts)
    )
    ((_, raw, _),) = list(iter_sample_clouds(folder, poses, frames, 30.0, 0.1, deskew=False))
    err, raw_err = _post_surface_error(fixed, sw), _post_surface_error(raw, sw)
    print(f"sample cloud post: de-skewed max {err.max():.3f} m, raw min {raw_err.min():.2f} m")
    assert len(fixed) >= 10 and (fidx == 0).all()
    assert err.max() < 0.05
    assert raw_err.min() > 1.0
    assert counts == DeskewCounts(deskewed=1)


def test_sample_cloud_scans_without_times_are_counted_raw(tmp_path: Path) -> None:
    sweeps = [swerve_sweep(t_stamp_s=t0) for t0 in (0.8, 0.9, 1.0)]
    folder, poses = _folder_and_poses(tmp_path, sweeps, with_times=False)
    counts = DeskewCounts()
    rows = list(
        iter_sample_clouds(folder, poses, np.array([[2, 1, 0]]), 30.0, 0.1, deskew_counts=counts)
    )
    assert len(rows) == 1 and set(rows[0][2].tolist()) == {0, 1, 2}
    assert counts == DeskewCounts(raw_no_time=3)
