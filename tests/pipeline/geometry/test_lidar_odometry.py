"""``drift-data register --odometry lidar`` (KISS-ICP) carries logs without odometry through
register, map, label and shard (issue 13): the real Ouster MCAP (LiDAR and IMU only), and
a simulated drive whose odometry table is removed."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode

REAL = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real"
OUSTER_MCAP = REAL / "pointcloudset-test-mcap" / "test.mcap"
runner = CliRunner()


def test_the_real_ouster_mcap_registers_with_lidar_odometry(tmp_path: Path) -> None:
    ex, reg = tmp_path / "extract", tmp_path / "register"
    assert runner.invoke(app, ["extract", str(OUSTER_MCAP), "--out", str(ex)]).exit_code == 0
    plain = runner.invoke(app, ["register", str(ex), "--out", str(reg)])
    assert plain.exit_code == ExitCode.MISSING_DATA and "no motion source" in plain.stderr
    r = runner.invoke(app, ["register", str(ex), "--out", str(reg), "--odometry", "lidar"])
    assert r.exit_code == 0, r.stderr
    (bag,) = [p for p in reg.iterdir() if p.is_dir()]
    report = json.loads((bag / "report.json").read_text())
    assert report["odometry"]["method"].startswith("KISS-ICP")
    assert report["odometry"]["scans_registered"] == 2
    # no static TF links base_link to the Ouster's os1_lidar: the LiDAR frame is the base
    assert report["odometry"]["extrinsic"] == {"os1_lidar": "none (LiDAR frame)"}
    odom = pq.read_table(bag / "lidar_odom.parquet")
    assert odom.num_rows == 2 and odom.column("x").to_numpy()[0] == 0.0
    bad = runner.invoke(app, ["register", str(ex), "--out", str(reg), "--odometry", "gps"])
    assert bad.exit_code == ExitCode.USAGE and "--odometry gps: expected one of" in bad.stderr


@pytest.fixture(scope="module")
def no_odometry(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s simulated drive, extracted, with its odom.parquet removed."""
    root = tmp_path_factory.mktemp("lidar_odom")
    sim = ["simulate", "--out", str(root / "sim"), "--worlds", "1", "--duration-s", "20"]
    assert runner.invoke(app, [*sim, "--formats", "mcap"]).exit_code == 0
    bag = root / "sim" / "world_000.mcap"
    assert runner.invoke(app, ["extract", str(bag), "--out", str(root / "ex")]).exit_code == 0
    for p in (root / "ex").glob("*/odom.parquet"):
        p.unlink()
    return root


def test_a_drive_without_odometry_goes_through_the_chain(no_odometry: Path) -> None:
    root = no_odometry
    args = ["register", str(root / "ex"), "--odometry", "lidar", "--ground-truth",
            str(root / "sim" / "truth")]  # fmt: skip
    digests = []
    for out in ("reg", "reg2"):
        r = runner.invoke(app, [*args, "--out", str(root / out), "--report", str(root / "s.json")])
        assert r.exit_code == 0, r.stderr
        digests.append(
            {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (root / out).glob("*/*")}
        )
    assert digests[0] == digests[1]  # one thread: the same poses on every run
    (bag,) = [p for p in (root / "reg").iterdir() if p.is_dir()]
    report = json.loads((bag / "report.json").read_text())
    truth = pq.read_table(root / "sim" / "truth" / "world_000.truth.parquet")
    tx, ty = truth.column("x").to_numpy(), truth.column("y").to_numpy()
    track = pq.read_table(bag / "lidar_odom.parquet")
    x, y = track.column("x").to_numpy(), track.column("y").to_numpy()
    # it moves the way the robot went (KISS-ICP under-reads travel on this flat, sparse
    # simulated ground; the figure is in the report, not held to a goal here)
    true_end, end = np.array([tx[-1] - tx[0], ty[-1] - ty[0]]), np.array([x[-1], y[-1]])
    cos = float(true_end @ end / np.linalg.norm(true_end) / np.linalg.norm(end))
    assert cos > 0.9 and 0.4 < np.linalg.norm(end) / np.linalg.norm(true_end) < 1.2
    assert np.isfinite(report["ate"]["odometry"]["xy_rmse_m"])  # scored against the truth
    for stage in (
        ["map", str(root / "reg"), "--extract", str(root / "ex"), "--out", str(root / "map")],
        ["label", str(root / "ex"), "--register", str(root / "reg"), "--map",
         str(root / "map"), "--out", str(root / "labels")],
    ):  # fmt: skip
        r = runner.invoke(app, stage)
        assert r.exit_code == 0, (stage[0], r.stderr)
    labels = pq.read_table(next((root / "labels").glob("*/labels.parquet")))
    assert labels.num_rows > 0


def test_the_voxel_and_deskew_of_a_lidar_track_can_be_set(no_odometry: Path) -> None:
    """``kiss_icp_track(voxel_m=..., deskew=...)``: what bench/probe_lidar_odom.py varies."""
    from pipeline.geometry.lidar_odometry import kiss_icp_track
    from pipeline.io.extracted import extract_folders

    (folder,) = extract_folders(no_odometry / "ex")
    shipped = kiss_icp_track(folder, lambda _f: None, min_range_m=0.5)
    probed = kiss_icp_track(folder, lambda _f: None, min_range_m=0.5, voxel_m=0.5, deskew=False)
    assert (shipped.record["voxel_m"], shipped.record["deskew"]) == (1.0, True)
    assert (probed.record["voxel_m"], probed.record["deskew"]) == (0.5, False)
    assert not np.allclose(shipped.position, probed.position, equal_nan=True)
