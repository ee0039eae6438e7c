from __future__ import annotations

import dataclasses
import json
from typing import TYPE_CHECKING

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from pipeline.sim.api import MANIFEST, SimConfig, simulate
from pipeline.sim.bagwriter import TOPICS
from pipeline.sim.lidar import point_dtype
from schemas.tables import check_version

if TYPE_CHECKING:
    from pathlib import Path

DURATION_S = 2.0
CFG = SimConfig(seed=3, worlds=1, duration_s=DURATION_S)
EXPECTED_COUNTS = {
    "/velodyne_points": 20,  # 10 Hz, each sweep complete within the drive
    "/odometry/filtered": 101,
    "/tf": 101,
    "/tf_static": 1,
    "/cmd_vel": 51,
}
FIELDS = ["x", "y", "z", "intensity", "ring", "time"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("sim")
    return out, simulate(CFG, out)


def _decode_cloud(data: np.ndarray | bytes, point_step: int) -> np.ndarray:
    assert point_step == 22
    return np.frombuffer(bytes(data), dtype=point_dtype(False))


def _read_rosbags(path: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def test_writes_all_four_formats(sim: tuple[Path, list[Path]]) -> None:
    out, paths = sim
    assert [p.name for p in paths] == [
        "world_000.bag",
        "world_000_ros2_sqlite3",
        "world_000_ros2_mcap",
        "world_000.mcap",
    ]
    assert all(p.exists() for p in paths)
    # nothing half-written is left behind
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("index", [0, 1, 2])
def test_rosbags_reads_each_bag_with_the_expected_topics(
    sim: tuple[Path, list[Path]], index: int
) -> None:
    _, paths = sim
    msgs = _read_rosbags(paths[index])
    assert {t: len(v) for t, v in msgs.items()} == EXPECTED_COUNTS
    t, cloud = msgs["/velodyne_points"][3]
    assert [f.name for f in cloud.fields] == FIELDS  # type: ignore[attr-defined]
    assert cloud.header.frame_id == "velodyne"  # type: ignore[attr-defined]
    assert cloud.height == 1 and cloud.is_dense  # type: ignore[attr-defined]
    pts = _decode_cloud(cloud.data, cloud.point_step)  # type: ignore[attr-defined]
    assert len(pts) == cloud.width > 5000  # type: ignore[attr-defined]
    assert np.all(np.isfinite(pts["x"])) and pts["ring"].max() <= 15
    assert len(np.unique(pts["ring"])) >= 8  # upper rings may see only sky in an open field
    stamp = cloud.header.stamp.sec * 10**9 + cloud.header.stamp.nanosec  # type: ignore[attr-defined]
    assert t == stamp + 100_000_000  # logged when the sweep completes
    _, static = msgs["/tf_static"][0]
    tr = static.transforms[0]  # type: ignore[attr-defined]
    assert (tr.header.frame_id, tr.child_frame_id) == ("base_link", "velodyne")
    assert tr.transform.translation.z == pytest.approx(CFG.lidar_height_m)
    _, odom = msgs["/odometry/filtered"][0]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")  # type: ignore[attr-defined]


def test_standalone_mcap_embeds_schemas_and_matches_the_bags(sim: tuple[Path, list[Path]]) -> None:
    _, paths = sim
    with paths[3].open("rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        assert header.profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == set(TOPICS.values())
        assert all(s.encoding == "ros2msg" and s.data for s in schemas.values())
        raw: dict[str, list[tuple[int, bytes]]] = {}
        for _, channel, message in reader.iter_messages():
            assert channel.message_encoding == "cdr"
            raw.setdefault(channel.topic, []).append((message.log_time, message.data))
    assert {t: len(v) for t, v in raw.items()} == EXPECTED_COUNTS
    # decode with only the embedded schema text: mcap_ros2 knows no ROS types itself
    with paths[3].open("rb") as fh:
        decoded = [
            (m.log_time, d)
            for _, _, m, d in make_reader(
                fh, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages(topics=["/velodyne_points"])
        ]
    ref = _read_rosbags(paths[1])["/velodyne_points"]
    for (t_m, msg), (t_b, msg_b) in zip(decoded, ref, strict=True):
        assert t_m == t_b
        assert [f.name for f in msg.fields] == FIELDS
        assert bytes(msg.data) == bytes(msg_b.data)  # type: ignore[attr-defined]


def test_ros1_bag_carries_identical_payloads(sim: tuple[Path, list[Path]]) -> None:
    _, paths = sim
    ros1 = _read_rosbags(paths[0])
    ros2 = _read_rosbags(paths[2])
    for topic in ("/velodyne_points", "/odometry/filtered", "/cmd_vel"):
        for (t1, m1), (t2, m2) in zip(ros1[topic], ros2[topic], strict=True):
            assert t1 == t2
            if topic == "/velodyne_points":
                assert bytes(m1.data) == bytes(m2.data)  # type: ignore[attr-defined]
            elif topic == "/cmd_vel":
                assert m1.linear.x == m2.linear.x  # type: ignore[attr-defined]
            else:
                assert m1.pose.pose.position.x == m2.pose.pose.position.x  # type: ignore[attr-defined]


def test_side_files_truth_and_occupancy(sim: tuple[Path, list[Path]]) -> None:
    out, paths = sim
    table = pq.read_table(out / "truth" / "world_000.truth.parquet")
    check_version("truth", table.schema.metadata, "truth")
    assert table.num_rows == EXPECTED_COUNTS["/odometry/filtered"]
    truth = table.to_pydict()
    assert (
        truth["x"][0] == 0.0
        and truth["y"][0] == 0.0
        and truth["qw"][0] == pytest.approx(1.0, abs=1e-3)
    )
    odom = _read_rosbags(paths[1])["/odometry/filtered"]
    first = odom[0][1]
    assert first.header.stamp.sec * 10**9 + first.header.stamp.nanosec == truth["stamp_ns"][0]  # type: ignore[attr-defined]
    assert first.pose.pose.position.x == 0.0  # type: ignore[attr-defined]
    last = odom[-1][1]
    assert np.hypot(last.pose.pose.position.x, last.pose.pose.position.y) > 0.5  # type: ignore[attr-defined]
    with np.load(out / "truth" / "world_000.occupancy.npz") as z:
        assert set(z.files) == {"grid", "origin", "resolution"}
        grid, origin, res = z["grid"], z["origin"], float(z["resolution"])
    assert grid.dtype == np.uint8 and set(np.unique(grid)) == {0, 100}
    assert origin.shape == (2,) and res == pytest.approx(0.1)
    # the robot starts at the odom origin, in free space
    ix, iy = np.floor((np.zeros(2) - origin) / res).astype(int)
    assert grid[iy, ix] == 0
    assert 0.01 < float((grid == 100).mean()) < 0.3


def test_rerun_skips_and_force_regenerates(sim: tuple[Path, list[Path]]) -> None:
    out, paths = sim
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["worlds"][0]["message_counts"] == EXPECTED_COUNTS
    assert manifest["point_step"] == 22
    mtime = paths[0].stat().st_mtime_ns
    assert simulate(CFG, out) == paths
    assert paths[0].stat().st_mtime_ns == mtime


def test_force_and_format_subset(tmp_path: Path) -> None:
    cfg = SimConfig(seed=3, worlds=1, duration_s=0.5, formats=("mcap",))
    first = simulate(cfg, tmp_path)
    assert [p.name for p in first] == ["world_000.mcap"]
    data = first[0].read_bytes()
    mtime = first[0].stat().st_mtime_ns
    again = simulate(cfg, tmp_path, force=True)
    assert again == first and first[0].stat().st_mtime_ns != mtime
    assert first[0].read_bytes() == data  # deterministic: the same bytes again


def test_another_simulation_is_replaced_only_with_force(tmp_path: Path) -> None:
    """`simulate` replaced a 60 s bag with a 10 s one without a word (issue 15)."""
    from pipeline.errors import UsageError

    two = SimConfig(seed=3, worlds=2, duration_s=0.5, formats=("mcap", "bag"))
    first = simulate(two, tmp_path)
    before = {p: p.read_bytes() for p in first}
    one = dataclasses.replace(two, worlds=1, duration_s=0.3, formats=("mcap",))
    with pytest.raises(UsageError) as err:
        simulate(one, tmp_path)
    msg = str(err.value)
    assert msg.startswith(f"{tmp_path}: holds the bags of another simulation (")
    assert "duration_s 0.5 -> 0.3" in msg and "pass --force to replace them" in msg
    assert {p: p.read_bytes() for p in first} == before  # nothing touched
    # --force replaces the run whole: the old run's other bags and truth files go
    (only,) = simulate(one, tmp_path, force=True)
    left = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert left == [
        MANIFEST,
        "truth/world_000.occupancy.npz",
        "truth/world_000.truth.parquet",
        "world_000.mcap",
    ]
    assert only.read_bytes() != before[first[0]]
    # a run cut short (no manifest) is resumed, not refused
    (tmp_path / MANIFEST).unlink()
    assert simulate(two, tmp_path) == first


def test_padded_point_layout(tmp_path: Path) -> None:
    cfg = SimConfig(seed=3, worlds=1, duration_s=0.3, formats=("ros2_sqlite3",), padded_points=True)
    (path,) = simulate(cfg, tmp_path)
    _, cloud = _read_rosbags(path)["/velodyne_points"][0]
    assert cloud.point_step == 32  # type: ignore[attr-defined]
    offsets = {f.name: f.offset for f in cloud.fields}  # type: ignore[attr-defined]
    assert offsets == {"x": 0, "y": 4, "z": 8, "intensity": 16, "ring": 20, "time": 24}
    pts = np.frombuffer(bytes(cloud.data), dtype=point_dtype(True))  # type: ignore[attr-defined]
    assert len(pts) == cloud.width and pts["ring"].max() <= 15  # type: ignore[attr-defined]
