"""``drift-data extract`` through typer's CliRunner: stdout, stderr and exit codes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from io_bags import REAL
from mcap.writer import Writer as McapWriter
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode


@pytest.fixture
def runner(monkeypatch: pytest.MonkeyPatch) -> CliRunner:
    monkeypatch.setenv("DRIFT_NO_PROGRESS", "1")
    return CliRunner()


def test_extract_prints_one_folder_per_bag(
    runner: CliRunner, tiny_bags: dict[str, Path], tmp_path: Path
) -> None:
    bags = [str(tiny_bags["ros1"]), str(tiny_bags["ros2-mcap"])]
    res = runner.invoke(app, ["extract", *bags, "--out", str(tmp_path / "ex")])
    assert res.exit_code == 0, res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 2
    for line in lines:
        assert (Path(line) / "manifest.json").is_file()
    assert "4 scans, 20 odom rows" in res.stderr
    again = runner.invoke(app, ["extract", *bags, "--out", str(tmp_path / "ex")])
    assert again.exit_code == 0
    assert again.stdout.splitlines() == lines
    assert "up to date" in again.stderr
    forced = runner.invoke(app, ["extract", bags[0], "--out", str(tmp_path / "ex"), "--force"])
    assert forced.exit_code == 0 and "4 scans" in forced.stderr


def test_extract_reads_bags_and_section_from_params(
    runner: CliRunner, tiny_bags: dict[str, Path], tmp_path: Path
) -> None:
    params = tmp_path / "params.yaml"
    params.write_text(
        f"bags:\n  - {tiny_bags['mcap-ros1'].parent}/*.mcap\nextract:\n  odom_topic: /tf\n"
    )
    res = runner.invoke(app, ["extract", "--out", str(tmp_path / "ex"), "--params", str(params)])
    assert res.exit_code == 0, res.stderr
    assert len(res.stdout.splitlines()) == 1
    # the CLI flag overrides the params section
    res2 = runner.invoke(
        app,
        [
            "extract",
            "--out",
            str(tmp_path / "ex2"),
            "--params",
            str(params),
            "--odom-topic",
            "/odometry/filtered",
        ],
    )
    assert res2.exit_code == 0, res2.stderr


def test_no_motion_is_a_warning_not_an_error(runner: CliRunner, tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        ["extract", str(REAL / "pointcloudset-test-mcap" / "test.mcap"), "--out", str(tmp_path)],
    )
    assert res.exit_code == 0
    assert "warning:" in res.stderr and "no motion source" in res.stderr


@pytest.mark.parametrize(
    ("args", "code", "match"),
    [
        (
            ["/no/such/bag.bag"],
            ExitCode.NOT_FOUND,
            r"^error: /no/such/bag.bag: no such file or folder",
        ),
        (
            [str(REAL / "rosbagjs-fixtures" / "empty-file.bag")],
            ExitCode.BAD_FORMAT,
            r"^error: .*empty-file.bag: the file is empty",
        ),
        ([str(REAL / "README.md")], ExitCode.BAD_FORMAT, r"^error: .*README.md: not a bag"),
        (
            [str(REAL / "rosbag2-tests" / "wrong_rmw_test_mcap")],
            ExitCode.BAD_FORMAT,
            r"unknown serialization format",
        ),
        (
            [str(REAL / "robot_localization-bags" / "test1.bag")],
            ExitCode.MISSING_DATA,
            r"no sensor_msgs/PointCloud2 topic.*/imu/data",
        ),
        (
            [str(REAL / "rosbagjs-fixtures" / "no-messages.bag")],
            ExitCode.MISSING_DATA,
            r"the log is empty",
        ),
        (
            [
                str(REAL / "ouster-sdk-bag" / "512x10_raw.bag"),
                "--lidar-topic",
                "/os_node0/metadata",
            ],
            ExitCode.MISSING_DATA,
            r"--lidar-topic /os_node0/metadata is std_msgs/msg/String, not PointCloud2",
        ),
        (
            [
                str(REAL / "sick_scan_xd-rms-lms" / "rms_1xxx_lms_1xx_movement_off.bag"),
                "--lidar-topic",
                "/scan",
            ],
            ExitCode.MISSING_DATA,
            r"pass --lidar-topic /cloud or --lidar-topic /cloud_radar_track",
        ),
    ],
)
def test_errors_are_one_line_with_exit_code(
    runner: CliRunner, tmp_path: Path, args: list[str], code: int, match: str
) -> None:
    res = runner.invoke(app, ["extract", *args, "--out", str(tmp_path)])
    assert res.exit_code == code
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr
    assert re.search(match, res.stderr), res.stderr
    assert res.stdout == ""


def test_missing_params_bags(runner: CliRunner, tmp_path: Path) -> None:
    params = tmp_path / "p.yaml"
    params.write_text("bags:\n  - nowhere/*.mcap\n")
    res = runner.invoke(app, ["extract", "--out", str(tmp_path), "--params", str(params)])
    assert res.exit_code == ExitCode.NOT_FOUND
    assert "no bag matches" in res.stderr and "drift-data simulate" in res.stderr


def test_missing_types_exit_code(runner: CliRunner, tmp_path: Path) -> None:
    # a log whose own PointCloud2 definition references a type it never defines
    bag = tmp_path / "custom.mcap"
    with bag.open("wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros2", library="drift-tests")
        sid = w.register_schema(
            "sensor_msgs/msg/PointCloud2", "ros2msg", b"uint32 height\nacme_msgs/Mystery thing\n"
        )
        cid = w.register_channel("/points", "cdr", sid)
        w.add_message(cid, log_time=1, data=b"\x00\x01\x00\x00" + bytes(8), publish_time=1)
        w.finish()
    res = runner.invoke(app, ["extract", str(bag), "--out", str(tmp_path / "o")])
    assert res.exit_code == ExitCode.MISSING_TYPES, res.stderr
    assert re.search(
        r"custom.mcap: missing type definitions: sensor_msgs/msg/PointCloud2 uses a type",
        res.stderr,
    )
    assert "--msg-dir" in res.stderr
