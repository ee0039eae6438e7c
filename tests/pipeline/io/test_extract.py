"""extract_bag on the tiny drive in every format and on the real logs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from io_bags import LIDAR, ODOM, REAL, Drive, cloud_points, write_mcap, write_ros1, write_ros2

from pipeline.errors import BagFormatError, MissingDataError, PipelineError
from pipeline.io.extract import ExtractConfig, extract_bag
from pipeline.io.extracted import ExtractFolder, list_column
from pipeline.io.readers import open_bag
from schemas import check_version

TABLE_FORMATS = ("ros1", "ros1-lz4", "ros2-sqlite3", "ros2-mcap", "mcap-ros2", "mcap-ros1")


@pytest.fixture(scope="module")
def extracted(
    tiny_bags: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("extract")
    return {k: extract_bag(p, out, ExtractConfig()).out_dir for k, p in tiny_bags.items()}


def test_tables_match_the_drive(extracted: dict[str, Path], drive: Drive) -> None:
    folder = ExtractFolder(extracted["ros1"])
    scans = folder.scans_table()
    check_version("scans", pq.ParquetFile(folder.path / "scans.parquet").schema_arrow.metadata, "t")
    assert scans.num_rows == drive.n_scans
    assert scans.column("n_points").to_pylist() == [drive.points - drive.n_nan] * drive.n_scans
    assert set(scans.column("frame_id").to_pylist()) == {"velodyne"}
    ref = cloud_points(0, drive)[drive.n_nan :]
    first = scans.slice(0, 1)
    np.testing.assert_array_equal(list_column(first, "y"), ref["y"])
    np.testing.assert_array_equal(list_column(first, "ring", np.uint16), ref["ring"])
    np.testing.assert_allclose(list_column(first, "t_offset"), ref["time"])
    odom = folder.odom()
    assert odom["stamp_ns"].shape == (drive.n_odom,)
    np.testing.assert_allclose(odom["vx"], 1.0)
    m = folder.manifest
    assert m["lidar"]["topic"] == LIDAR
    assert m["motion"]["topic"] == ODOM and m["motion"]["kind"] == "odometry"
    assert "--odom-topic /tf" in m["motion"]["alternatives"]
    assert m["points"]["dropped_nonfinite"] == drive.n_nan * drive.n_scans
    assert m["topics"][LIDAR]["count"] == drive.n_scans
    assert folder.tf_static()[0].parent == "base_link"
    np.testing.assert_allclose(folder.tf_static()[0].translation, (0.1, 0.0, 0.7), rtol=1e-6)


@pytest.mark.parametrize("kind", TABLE_FORMATS[1:])
def test_every_format_gives_identical_tables(extracted: dict[str, Path], kind: str) -> None:
    base, other = extracted["ros1"], extracted[kind]
    for name in ("scans.parquet", "odom.parquet"):
        assert pq.read_table(other / name).equals(pq.read_table(base / name)), name
    assert json.loads((other / "tf_static.json").read_text()) == json.loads(
        (base / "tf_static.json").read_text()
    )


def test_rerun_skips_and_force_redoes(tiny_bags: dict[str, Path], tmp_path: Path) -> None:
    bag = tiny_bags["mcap-ros2"]
    first = extract_bag(bag, tmp_path, ExtractConfig())
    assert not first.skipped
    assert first.out_dir.name.endswith("-drive") and len(first.out_dir.name.split("-")[0]) == 8
    mtime = (first.out_dir / "scans.parquet").stat().st_mtime_ns
    again = extract_bag(bag, tmp_path, ExtractConfig())
    assert again.skipped and (again.out_dir / "scans.parquet").stat().st_mtime_ns == mtime
    changed = extract_bag(bag, tmp_path, ExtractConfig(row_group_scans=2))
    assert not changed.skipped
    forced = extract_bag(bag, tmp_path, ExtractConfig(row_group_scans=2), force=True)
    assert not forced.skipped
    assert sorted(p.name for p in tmp_path.iterdir()) == [first.out_dir.name]


def test_the_same_bag_gives_the_same_bytes_in_another_checkout(
    tiny_bags: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two clones at different paths extract `data/x.mcap` to byte-identical folders (the
    manifest once held the bag's absolute path)."""
    files = {}
    for clone in ("a", "b-elsewhere"):
        root = tmp_path / clone
        (root / "data").mkdir(parents=True)
        shutil.copy2(tiny_bags["mcap-ros2"], root / "data" / "x.mcap")
        monkeypatch.chdir(root)
        out = extract_bag(Path("data") / "x.mcap", Path("extract"), ExtractConfig()).out_dir
        files[clone] = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*"))}
    assert files["a"] == files["b-elsewhere"]
    assert json.loads(files["a"][Path("manifest.json")])["source"] == "data/x.mcap"


def test_tf_derived_odometry(tiny_bags: dict[str, Path], tmp_path: Path, drive: Drive) -> None:
    res = extract_bag(tiny_bags["ros2-sqlite3"], tmp_path, ExtractConfig(odom_topic="/tf"))
    odom = ExtractFolder(res.out_dir).odom()
    assert res.manifest["motion"]["kind"] == "tf"
    assert odom["stamp_ns"].shape == (drive.n_odom,)
    # the drive moves 0.02 m and turns 0.01 rad per 20 ms sample: 1 m/s forward, 0.5 rad/s
    np.testing.assert_allclose(odom["wz"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(np.hypot(odom["vx"], odom["vy"]), 1.0, rtol=1e-3)


def test_topic_overrides_must_exist(tiny_bags: dict[str, Path], tmp_path: Path) -> None:
    bag = tiny_bags["ros1"]
    with pytest.raises(
        MissingDataError,
        match=r"--lidar-topic /nope is not in the log; pass --lidar-topic /velodyne_points",
    ):
        extract_bag(bag, tmp_path, ExtractConfig(lidar_topic="/nope"))
    with pytest.raises(
        MissingDataError,
        match=r"--odom-topic /velodyne_points is sensor_msgs/msg/PointCloud2.*"
        r"--odom-topic /odometry/filtered",
    ):
        extract_bag(bag, tmp_path, ExtractConfig(odom_topic=LIDAR))


def test_no_motion_source_extracts_scans_with_warning(tmp_path: Path) -> None:
    res = extract_bag(REAL / "pointcloudset-test-mcap" / "test.mcap", tmp_path, ExtractConfig())
    folder = ExtractFolder(res.out_dir)
    assert not folder.has_odometry
    assert any("no motion source" in w for w in res.manifest["warnings"])
    with pytest.raises(MissingDataError, match="no motion source"):
        folder.require_odometry()


def test_ouster_mcap_ros1_profile(tmp_path: Path) -> None:
    res = extract_bag(REAL / "pointcloudset-test-mcap" / "test.mcap", tmp_path, ExtractConfig())
    m = res.manifest
    assert (m["format"], m["profile"]) == ("mcap", "ros1")
    assert m["lidar"]["topic"] == "/os1_cloud_node/points"
    scans = ExtractFolder(res.out_dir).scans_table()
    assert scans.num_rows == 2
    n = scans.column("n_points").to_pylist()
    dropped = m["points"]["dropped_nonfinite"] + m["points"]["dropped_zero"]
    assert sum(n) + dropped == 2 * 2048 * 64 and dropped > 0
    assert set(scans.column("frame_id").to_pylist()) == {"os1_lidar"}
    ring = list_column(scans, "ring", np.uint16)
    assert ring.max() == 63
    t = list_column(scans, "t_offset")
    assert t.min() >= 0.0 and t.max() < 0.11  # ns since scan start -> seconds
    assert list_column(scans, "intensity").shape == ring.shape
    assert {(s.parent, s.child) for s in ExtractFolder(res.out_dir).tf_static()} >= {
        ("os1_sensor", "os1_lidar")
    }


def test_sick_2d_cloud_and_slash_frames(tmp_path: Path) -> None:
    bag = REAL / "sick_scan_xd-rms-lms" / "rms_1xxx_lms_1xx_movement_off.bag"
    with open_bag(bag) as r:
        raw = r.deserialize(next(iter(r.messages(["/tf"]))))
        assert raw.transforms[0].header.frame_id.startswith("/")
    res = extract_bag(bag, tmp_path, ExtractConfig())
    m = res.manifest
    assert m["lidar"]["topic"] == "/cloud"  # the dense laser, not the sparse radar clouds
    assert "--lidar-topic /cloud_radar_track" in m["lidar"]["alternatives"]
    scans = ExtractFolder(res.out_dir).scans_table()
    assert scans.num_rows == 89
    # each scan keeps exactly its cloud's finite points off the origin (of 541), decoded
    # here with numpy from the message's own field offsets
    expected = []
    with open_bag(bag) as r:
        for raw_msg in r.messages(["/cloud"]):
            msg = r.deserialize(raw_msg)
            assert msg.width * msg.height == 541
            off = {f.name: f.offset for f in msg.fields}
            rows = np.frombuffer(bytes(msg.data), np.uint8).reshape(-1, msg.point_step)
            xyz = np.stack(
                [rows[:, off[k] : off[k] + 4].copy().view(np.float32)[:, 0] for k in "xyz"], 1
            )
            expected.append(int((np.isfinite(xyz).all(1) & (np.abs(xyz).sum(1) > 0)).sum()))
    assert scans.column("n_points").to_pylist() == expected
    assert min(expected) < 541  # the bag has invalid returns to drop
    tf = json.loads((res.out_dir / "tf_static.json").read_text())
    assert tf and all(
        not d["parent"].startswith("/") and not d["child"].startswith("/") for d in tf
    )
    assert not (res.out_dir / "odom.parquet").exists()


@pytest.mark.parametrize(
    ("rel", "match"),
    [
        (
            "robot_localization-bags/test1.bag",
            r"no sensor_msgs/PointCloud2 topic.*"
            r"/husky_velocity_controller/odom \(nav_msgs/msg/Odometry, 3952\)",
        ),
        (
            "rosbagjs-fixtures/example-bz2.bag",
            r"no sensor_msgs/PointCloud2 topic.*/turtle1/cmd_vel",
        ),
        (
            "rosbag2-tests/talker_sqlite3",
            r"no sensor_msgs/PointCloud2 topic.*/topic \(std_msgs/msg/String, 10\)",
        ),
        ("rosbag2-tests/wbag_mcap_split", r"no sensor_msgs/PointCloud2 topic.*AAA"),
        (
            "rosbag2-tests/topics_and_service_events_mcap",
            r"no sensor_msgs/PointCloud2 topic.*_service_event",
        ),
        ("rosbagjs-fixtures/no-messages.bag", r"no-messages.bag: the log is empty"),
        ("rosbag2-tests/empty_bag_sqlite3", r"empty_bag_sqlite3: the log is empty"),
    ],
)
def test_real_logs_without_lidar_fail_clearly(rel: str, match: str, tmp_path: Path) -> None:
    with pytest.raises(MissingDataError, match=match):
        extract_bag(REAL / rel, tmp_path, ExtractConfig())
    assert list(tmp_path.iterdir()) == []


def test_nebula_packets_decode_with_the_users_msg_dir_too(tmp_path: Path) -> None:
    pkg = tmp_path / "msgs" / "velodyne_msgs" / "msg"
    pkg.mkdir(parents=True)
    (pkg / "VelodynePacket.msg").write_text("builtin_interfaces/Time stamp\nuint8[1206] data\n")
    (pkg / "VelodyneScan.msg").write_text("std_msgs/Header header\nVelodynePacket[] packets\n")
    cfg = ExtractConfig(msg_dir=str(tmp_path / "msgs"))
    result = extract_bag(REAL / "nebula-vlp16", tmp_path / "out", cfg)
    assert result.manifest["extracted"]["scans"] == 4
    assert result.manifest["lidar"]["kind"] == "velodyne"


@pytest.mark.parametrize(
    ("rel", "err", "match"),
    [
        ("rosbagjs-fixtures/empty-file.bag", BagFormatError, "the file is empty"),
        ("rosbag2-tests/wrong_rmw_test_mcap", BagFormatError, "unknown serialization format"),
    ],
)
def test_real_bad_inputs(rel: str, err: type[PipelineError], match: str, tmp_path: Path) -> None:
    with pytest.raises(err, match=match):
        extract_bag(REAL / rel, tmp_path, ExtractConfig())


def test_truncated_mcap_extracts_prefix(tmp_path: Path) -> None:
    src = tmp_path / "full.mcap"
    drive = Drive(n_scans=6, n_odom=30)
    write_mcap(src, drive, "ros2")
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    res = extract_bag(cut, tmp_path / "out", ExtractConfig())
    # the bag is one zstd chunk and then its summary; 80 % cuts into the summary, so every
    # message is readable (a cut inside the chunk loses them all), point for point
    # against the points the bag was written from
    k = res.manifest["extracted"]["scans"]
    assert res.manifest["extracted"] == {"scans": 6, "odom": 30, "tf_static": 1}
    seen = 0
    for scan in ExtractFolder(res.out_dir).iter_scans():
        want = cloud_points(scan.index, drive)[drive.n_nan :]
        np.testing.assert_array_equal(scan.xyz[:, 0], want["x"])
        np.testing.assert_array_equal(scan.xyz[:, 1], want["y"])
        seen += 1
    assert seen == k
    assert any("truncated" in w for w in res.manifest["warnings"])
    inside = tmp_path / "inside.mcap"
    inside.write_bytes(data[: int(len(data) * 0.5)])
    with pytest.raises(MissingDataError, match=r"inside\.mcap: the log is empty"):
        extract_bag(inside, tmp_path / "out2", ExtractConfig())


def _assert_the_first_scans(out_dir: Path, drive: Drive, n: int) -> None:
    """The extract holds the drive's first ``n`` scans, every one point for point."""
    seen = []
    for scan in ExtractFolder(out_dir).iter_scans():
        want = cloud_points(scan.index, drive)[drive.n_nan :]
        np.testing.assert_array_equal(scan.xyz[:, 0], want["x"])
        np.testing.assert_array_equal(scan.xyz[:, 2], want["z"])
        seen.append(scan.index)
    assert seen == list(range(n))


@pytest.mark.parametrize("frac", [0.4, 0.7, 0.95])
@pytest.mark.parametrize("kind", ["ros1", "ros1-lz4", "ros2-mcap", "ros2-sqlite3"])
def test_truncated_bags_extract_their_readable_prefix(
    kind: str, frac: float, tmp_path: Path
) -> None:
    """A ROS1 bag (plain or lz4 chunks) or a ROS2 bag with mcap or sqlite3 storage, cut at
    40, 70 and 95 %: the scans before the cut are extracted, every one of them point for
    point, and the manifest says what was lost. The mcap storage here is 3 uncompressed
    chunks of about 1 MB, so 40 % cuts inside the first: its whole records are kept."""
    drive = Drive(n_scans=400, points=150, n_odom=400)
    if kind.startswith("ros1"):
        src = write_ros1(tmp_path / "full.bag", drive, "lz4" if kind == "ros1-lz4" else None)
        cut = tmp_path / "cut.bag"
        cut.write_bytes(src.read_bytes()[: int(src.stat().st_size * frac)])
    else:
        src = write_ros2(tmp_path / "full", drive, kind.removeprefix("ros2-"))
        cut = tmp_path / "cut"
        shutil.copytree(src, cut)
        storage = next(p for p in cut.iterdir() if p.suffix in (".mcap", ".db3"))
        storage.write_bytes(storage.read_bytes()[: int(storage.stat().st_size * frac)])
    res = extract_bag(cut, tmp_path / "out", ExtractConfig())
    scans = res.manifest["extracted"]["scans"]
    assert (frac - 0.4) * drive.n_scans < scans < drive.n_scans
    assert any("readable prefix" in w for w in res.manifest["warnings"])
    # the scans that came out are the whole bag's first ones, point for point (the one a
    # cut falls inside must not come out with a zeroed tail)
    _assert_the_first_scans(res.out_dir, drive, scans)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_an_mcap_cut_inside_its_one_compressed_chunk_keeps_the_chunks_whole_records(
    compression: str, tmp_path: Path
) -> None:
    """The whole drive in one compressed chunk, cut at 50 %: the chunk's bytes decompress
    as a stream, and the scans whose records lie before the cut come out point for point."""
    drive = Drive(n_scans=200, points=150, n_odom=200)
    src = write_mcap(tmp_path / "full.mcap", drive, compression=compression, chunk_size=1 << 26)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    res = extract_bag(cut, tmp_path / "out", ExtractConfig())
    scans = res.manifest["extracted"]["scans"]
    assert 0.2 * drive.n_scans < scans < drive.n_scans
    assert any("records of a chunk cut short" in w for w in res.manifest["warnings"])
    _assert_the_first_scans(res.out_dir, drive, scans)


def test_ros2_sqlite3_bag_cut_inside_its_first_pages_names_the_recovery(tmp_path: Path) -> None:
    """Cut before any message row, nothing is readable: a format error, with the fix."""
    src = write_ros2(tmp_path / "full", Drive(n_scans=40), "sqlite3")
    cut = tmp_path / "cut"
    shutil.copytree(src, cut)
    db = next(p for p in cut.iterdir() if p.suffix == ".db3")
    db.write_bytes(db.read_bytes()[:200])
    with pytest.raises(BagFormatError, match=r"cut: cannot read the ROS2 bag.*\.recover"):
        extract_bag(cut, tmp_path / "out", ExtractConfig())


@pytest.fixture(scope="module")
def small_bytes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    root = tmp_path_factory.mktemp("fuzz")
    d = Drive(n_scans=2, points=8, n_odom=4, n_nan=1)
    return {
        "bag": write_ros1(root / "s.bag", d).read_bytes(),
        "mcap": write_mcap(root / "s.mcap", d, "ros1").read_bytes(),
    }


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    kind=st.sampled_from(["bag", "mcap"]),
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=4),
)
def test_damaged_bags_only_raise_pipeline_errors(
    small_bytes: dict[str, bytes],
    tmp_path: Path,
    kind: str,
    cut: float,
    flips: list[tuple[float, int]],
) -> None:
    data = bytearray(small_bytes[kind])
    for where, xor in flips:
        data[min(int(where * len(data)), len(data) - 1)] ^= xor
    data = data[: max(1, int(cut * len(data))) if cut < 1.0 else len(data)]
    path = tmp_path / f"damaged.{kind}"
    path.write_bytes(bytes(data))
    out = tmp_path / "out"
    try:
        try:
            res = extract_bag(path, out, ExtractConfig(), force=True)
        except PipelineError as err:
            # one line naming the file, and nothing left under an output name
            assert "\n" not in str(err) and str(path) in str(err), str(err)
            assert not list(out.rglob("manifest.json")) and not list(out.rglob("*.parquet"))
            return
        # what came out is whole: every scan the manifest counts, finite points, a
        # readable odometry table
        folder = ExtractFolder(res.out_dir)
        assert folder.scans_table().num_rows == res.manifest["extracted"]["scans"]
        n = 0
        for scan in folder.iter_scans():
            assert scan.xyz.ndim == 2 and scan.xyz.shape[1] == 3
            assert np.isfinite(scan.xyz).all()
            n += 1
        assert n == res.manifest["extracted"]["scans"]
        if folder.has_odometry:
            assert len(folder.odom()["stamp_ns"]) == res.manifest["extracted"]["odom"]
    finally:
        shutil.rmtree(out, ignore_errors=True)
