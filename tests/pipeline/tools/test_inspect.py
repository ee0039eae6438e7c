"""``drift-data inspect BAG`` on real logs (issue 13): topics and rates, the TF tree, the
point layout or packets, extract's choices, and what later stages lack with the fix."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode

REAL = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real"
runner = CliRunner()


def _inspect(bag: Path) -> dict:
    result = runner.invoke(app, ["inspect", str(bag), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_the_ouster_mcap_shows_its_layout_tree_and_missing_motion() -> None:
    ins = _inspect(REAL / "pointcloudset-test-mcap" / "test.mcap")
    topics = {t["topic"]: t for t in ins["topics"]}
    assert topics["/os1_cloud_node/imu"]["count"] == 17  # the README's IMU x17
    assert topics["/os1_cloud_node/points"]["type"] == "sensor_msgs/msg/PointCloud2"
    assert ins["lidar"]["topic"] == "/os1_cloud_node/points"
    layout = ins["lidar"]["layout"]
    assert (layout["width"], layout["height"], layout["point_step"]) == (2048, 64, 48)
    assert [f["name"] for f in layout["fields"]][:3] == ["x", "y", "z"]
    assert {"parent": "os1_sensor", "child": "os1_lidar", "from": "/tf_static"} in ins["tf_edges"]
    assert ins["motion"]["kind"] == "none"
    # the fix names the robot profile's field and the flag
    assert any(
        "odometry: lidar in the robot profile" in m["fix"] and "--odometry lidar" in m["fix"]
        for m in ins["missing"]
    )


def test_packet_bags_name_their_packets_and_the_decoder() -> None:
    ins = _inspect(REAL / "ouster-sdk-bag" / "512x10_raw.bag")
    assert ins["lidar"] == {
        "topic": "/os_node0/lidar_packets",
        "kind": "ouster",
        "why": "no PointCloud2 topic; Ouster lidar packets, decoded with ouster-sdk",
        "alternatives": [],
    }
    decoded = {p["topic"]: p["decoded_by_extract"] for p in ins["packets"]}
    assert decoded == {"/os_node0/lidar_packets": "yes", "/os_node0/imu_packets": "no"}
    rate = {t["topic"]: t["rate_hz"] for t in ins["topics"]}["/os_node0/lidar_packets"]
    assert 300 < rate < 340  # 32 packets of 16 columns: 512 columns at 10 Hz -> 320 Hz
    nebula = _inspect(REAL / "nebula-vlp16")
    assert nebula["lidar"]["kind"] == "velodyne" and nebula["format"].startswith("ros2")


def test_a_missing_bag_is_exit_3() -> None:
    result = runner.invoke(app, ["inspect", "/nope/x.bag"])
    assert result.exit_code == ExitCode.NOT_FOUND
    assert (
        result.stderr.strip()
        == "error: /nope/x.bag: no such file or folder; check the path of the bag"
    )
