"""The facts ``../shared/data/real/README.md`` states about each real log, checked by
decoding every message (not by reading the bag's own index or summary counts)."""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import numpy as np
import pytest
from io_bags import REAL

from pipeline.io.readers import open_bag

if TYPE_CHECKING:
    from pathlib import Path


def _decoded(path: Path, topics: list[str]) -> tuple[Counter[str], dict[str, object]]:
    """Messages per topic that deserialize, and the first decoded message of each."""
    counts: Counter[str] = Counter()
    first: dict[str, object] = {}
    with open_bag(path) as r:
        for raw in r.messages(topics):
            msg = r.deserialize(raw)
            counts[raw.topic] += 1
            first.setdefault(raw.topic, msg)
    return counts, first


def test_the_husky_bag_decodes_its_odometry_imu_and_fix() -> None:
    counts, first = _decoded(
        REAL / "robot_localization-bags" / "test1.bag",
        ["/husky_velocity_controller/odom", "/imu/data", "/fix"],
    )
    assert counts == {"/husky_velocity_controller/odom": 3952, "/imu/data": 11865, "/fix": 989}
    odom = first["/husky_velocity_controller/odom"]
    assert (odom.header.frame_id.lstrip("/"), odom.child_frame_id.lstrip("/")) == (  # type: ignore[attr-defined]
        "odom",
        "base_link",
    )
    fix = first["/fix"]
    assert -90 <= fix.latitude <= 90 and -180 <= fix.longitude <= 180  # type: ignore[attr-defined]


def test_the_sick_bag_has_89_clouds_of_541_points_and_17_tf_with_slashed_frames() -> None:
    counts, first = _decoded(
        REAL / "sick_scan_xd-rms-lms" / "rms_1xxx_lms_1xx_movement_off.bag", ["/cloud", "/tf"]
    )
    assert counts == {"/cloud": 89, "/tf": 17}
    cloud = first["/cloud"]
    assert (cloud.width, cloud.height) == (541, 1)  # type: ignore[attr-defined]
    assert {f.name for f in cloud.fields} >= {"x", "y", "z", "intensity"}  # type: ignore[attr-defined]
    tf = first["/tf"]
    assert all(t.header.frame_id.startswith("/") for t in tf.transforms)  # type: ignore[attr-defined]


def test_the_ouster_mcap_has_2_organized_clouds_and_17_imu() -> None:
    counts, first = _decoded(
        REAL / "pointcloudset-test-mcap" / "test.mcap",
        ["/os1_cloud_node/points", "/os1_cloud_node/imu", "/tf_static"],
    )
    assert counts == {"/os1_cloud_node/points": 2, "/os1_cloud_node/imu": 17, "/tf_static": 1}
    cloud = first["/os1_cloud_node/points"]
    assert (cloud.width, cloud.height, cloud.point_step) == (2048, 64, 48)  # type: ignore[attr-defined]
    assert cloud.header.frame_id == "os1_lidar"  # type: ignore[attr-defined]


def test_the_ouster_packet_bag_has_32_lidar_10_imu_packets_and_its_metadata() -> None:
    counts, first = _decoded(
        REAL / "ouster-sdk-bag" / "512x10_raw.bag",
        ["/os_node0/lidar_packets", "/os_node0/imu_packets", "/os_node0/metadata"],
    )
    assert counts == {
        "/os_node0/lidar_packets": 32,
        "/os_node0/imu_packets": 10,
        "/os_node0/metadata": 1,
    }
    assert '"lidar_mode"' in first["/os_node0/metadata"].data  # type: ignore[attr-defined]


def test_the_nebula_bag_has_4_velodyne_scans_and_its_pcd_14831_points() -> None:
    counts, first = _decoded(REAL / "nebula-vlp16", ["/velodyne_packets"])
    if not counts:  # the topic name is the bag's; take the one VelodyneScan topic
        with open_bag(REAL / "nebula-vlp16") as r:
            names = [t.name for t in r.topics.values() if t.msgtype.endswith("VelodyneScan")]
        counts, first = _decoded(REAL / "nebula-vlp16", names)
    assert list(counts.values()) == [4]
    scan = next(iter(first.values()))
    assert len(scan.packets) > 0  # type: ignore[attr-defined]
    pcd = next((REAL / "nebula-vlp16").glob("*.pcd"))
    header: dict[str, str] = {}
    with pcd.open("rb") as fh:
        for raw in fh:
            key, _, value = raw.decode("ascii").strip().partition(" ")
            header[key] = value
            if key == "DATA":
                break
    assert int(header["POINTS"]) == 14831
    assert header["FIELDS"].split()[:4] == ["x", "y", "z", "intensity"]
    assert np.prod([int(v) for v in header["WIDTH"].split()]) * int(header["HEIGHT"]) == 14831


@pytest.mark.parametrize("name", ["example.bag", "example-bz2.bag", "example-lz4.bag"])
def test_the_turtlesim_bag_reads_the_same_in_every_compression(name: str) -> None:
    with open_bag(REAL / "rosbagjs-fixtures" / name) as r:
        got = Counter(m.topic for m in r.messages())
    with open_bag(REAL / "rosbagjs-fixtures" / "example.bag") as r:
        want = Counter(m.topic for m in r.messages())
    assert got == want and sum(got.values()) == 8647
