from __future__ import annotations

import functools
import json
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d
import pyarrow.parquet as pq
import pytest
from scene_factory import (
    Drive,
    odom_from_planar,
    simulated_drive,
    tf_static_entries,
    write_truth,
)
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode, MissingDataError
from pipeline.geometry.poses import read_poses
from pipeline.geometry.register import RegisterConfig, register_bag, write_summary
from pipeline.io.extracted import ExtractFolder
from schemas import spec

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

runner = CliRunner()


@functools.cache
def _drive() -> Drive:
    return simulated_drive(n_scans=30, n_azimuth=600, yaw_drift=0.04, scale_drift=0.06)


def _odom(d: Drive) -> dict[str, np.ndarray]:
    return odom_from_planar(d.odom_stamps, d.odom_xyyaw)


def test_register_writes_poses_map_and_report_and_icp_beats_drifting_odometry(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans, _odom(d), tf_static_entries())
    write_truth(tmp_path / "truth" / "testbag.truth.parquet", d.odom_stamps, d.truth_xyyaw)
    report, ran = register_bag(
        ExtractFolder(folder), tmp_path / "reg", RegisterConfig(), tmp_path / "truth"
    )
    assert ran
    out = tmp_path / "reg" / folder.name
    pf = pq.ParquetFile(out / "poses.parquet")
    assert pf.schema_arrow.remove_metadata().equals(spec("poses").schema)
    track = read_poses(out)
    assert len(track) == 30 and track.usable.all()
    assert report["counts"]["icp"] >= 27  # all but the first scan (no map yet)
    assert np.isfinite(track.icp_fitness[1:]).all()
    ate = report["ate"]
    assert ate["registered"]["rmse_m"] < 0.5 * ate["odometry"]["rmse_m"]
    assert ate["registered"]["rmse_m"] < 0.06
    # the odometry-only columns hold the plain interpolated odometry
    np.testing.assert_allclose(track.odom_position[::1, :2], d.odom_xyyaw[::5, :2][:30], atol=1e-9)
    cloud = o3d.io.read_point_cloud(str(out / "map.pcd"))
    assert len(cloud.points) == report["map_points"] > 1000
    write_summary(tmp_path / "reg", [report])
    summary = json.loads((tmp_path / "reg" / "summary.json").read_text())
    assert (
        summary["bags"][folder.name]["ate"]["registered"]["rmse_m"] == ate["registered"]["rmse_m"]
    )


def test_register_without_icp_equals_odometry(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:8], _odom(d), tf_static_entries())
    report, _ = register_bag(ExtractFolder(folder), tmp_path / "reg", RegisterConfig(icp=False))
    track = read_poses(tmp_path / "reg" / folder.name)
    np.testing.assert_allclose(track.position, track.odom_position)
    assert report["counts"]["odom"] == 8 and np.isnan(track.icp_fitness).all()


def test_register_marks_and_counts_gaps_and_empty_scans(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    odom = _odom(d)
    # drop odometry between scans 10 and 13 (0.3 s gap), and start odometry after scan 0
    t = odom["stamp_ns"]
    keep = ~((t > d.scan_stamps[10]) & (t < d.scan_stamps[13])) & (t > d.scan_stamps[0])
    odom = {k: v[keep] for k, v in odom.items()}
    scans = list(d.scans[:20])
    scans[5] = (scans[5][0], np.zeros((0, 3), np.float32))
    folder = extract_factory(scans, odom, tf_static_entries())
    report, _ = register_bag(ExtractFolder(folder), tmp_path / "reg", RegisterConfig(icp=False))
    track = read_poses(tmp_path / "reg" / folder.name)
    # scan 0 precedes odometry; scans 11, 12 sit inside the 0.3 s gap (10 and 13 hit samples)
    assert report["counts"] == {"icp": 0, "odom": 16, "gap": 3, "empty": 1}
    assert report["scans_outside_odometry"] == 1 and report["scans_across_odom_gaps"] == 2
    assert track.source[0] == "gap" and np.isnan(track.position[0]).all()
    assert list(track.source[10:14]) == ["odom", "gap", "gap", "odom"]
    assert np.isfinite(track.position[11]).all()  # marked, with the odometry-chained value
    assert track.source[5] == "empty" and not track.usable[[0, 5, 11, 12]].any()


def test_register_refuses_folder_without_odometry(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:3], None, tf_static_entries())
    with pytest.raises(
        MissingDataError, match=r"0123abcd_testbag: no motion source \(no odom.parquet\)"
    ):
        register_bag(ExtractFolder(folder), tmp_path / "reg", RegisterConfig())
    result = runner.invoke(app, ["register", str(folder.parent), "--out", str(tmp_path / "reg")])
    assert result.exit_code == ExitCode.MISSING_DATA
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "no motion source" in lines[0]
    assert not (tmp_path / "reg").exists()  # nothing half-written


def test_register_refuses_all_empty_scans(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    empty = [(s, np.zeros((0, 3), np.float32)) for s, _ in d.scans[:4]]
    folder = extract_factory(empty, _odom(d), tf_static_entries())
    with pytest.raises(MissingDataError, match=r"0123abcd_testbag: all 4 scans are empty"):
        register_bag(ExtractFolder(folder), tmp_path / "reg", RegisterConfig())
    result = runner.invoke(app, ["register", str(folder.parent), "--out", str(tmp_path / "reg")])
    assert result.exit_code == ExitCode.MISSING_DATA
    assert result.stderr.count("\n") == 1 and "all 4 scans are empty" in result.stderr


def test_register_refuses_missing_extrinsic(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:3], _odom(d), [])
    with pytest.raises(
        MissingDataError, match=r"no static transform links 'velodyne' to 'base_link'"
    ):
        register_bag(ExtractFolder(folder), tmp_path / "reg", RegisterConfig())
    assert not (tmp_path / "reg" / folder.name).exists()


def test_register_cli_skips_unchanged_and_recomputes_on_change(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:6], _odom(d), tf_static_entries())
    out = tmp_path / "reg"
    args = ["register", str(folder.parent), "--out", str(out), "--no-icp"]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.stderr
    assert "registered" in first.stderr
    poses = out / folder.name / "poses.parquet"
    stamp = poses.stat().st_mtime_ns
    second = runner.invoke(app, args)
    assert second.exit_code == 0 and "unchanged, skipped" in second.stderr
    assert poses.stat().st_mtime_ns == stamp
    params = tmp_path / "params.yaml"
    params.write_text("register:\n  max_odom_gap_s: 0.05\n")
    third = runner.invoke(app, [*args, "--params", str(params)])
    assert third.exit_code == 0 and "registered" in third.stderr
    assert (
        json.loads((out / folder.name / "report.json").read_text())["params"]["max_odom_gap_s"]
        == 0.05
    )
    forced = runner.invoke(
        app, [*args, "--params", str(params), "--force", "--report", str(tmp_path / "m.json")]
    )
    assert forced.exit_code == 0 and "unchanged" not in forced.stderr
    assert folder.name in json.loads((tmp_path / "m.json").read_text())["bags"]
    # the old flag name still works, with a warning that names the new one
    old = runner.invoke(app, [*args, "--summary", str(tmp_path / "old.json")])
    assert old.exit_code == 0, old.output
    assert "--summary is now --report" in old.stderr
    assert folder.name in json.loads((tmp_path / "old.json").read_text())["bags"]


def test_register_cli_missing_params_file(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:2], _odom(d), tf_static_entries())
    result = runner.invoke(
        app, ["register", str(folder.parent), "--params", str(tmp_path / "nope.yaml")]
    )
    assert result.exit_code == ExitCode.NOT_FOUND and "params file not found" in result.stderr


def test_register_cli_missing_ground_truth_folder(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:2], _odom(d), tf_static_entries())
    args = ["register", str(folder.parent), "--ground-truth", str(tmp_path / "nope")]
    result = runner.invoke(app, args)
    assert result.exit_code == ExitCode.NOT_FOUND
    assert "no such ground-truth folder" in result.stderr
