"""Bag readers: format detection, real logs, the MCAP conformance corpus, --msg-dir."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import pytest
from io_bags import REAL

from pipeline.errors import BagFormatError, InputNotFoundError, MissingTypesError, PipelineError
from pipeline.io.readers import BagFormat, detect_format, open_bag

if TYPE_CHECKING:
    from pathlib import Path

CONFORMANCE = sorted((REAL / "mcap-conformance" / "data").rglob("*.mcap"))
VELODYNE_MSGS = {
    "VelodynePacket.msg": "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    "VelodyneScan.msg": "std_msgs/Header header\nVelodynePacket[] packets\n",
}


def _expected_messages(mcap: Path) -> int:
    records = json.loads(mcap.with_suffix(".json").read_text())["records"]
    return sum(1 for r in records if r["type"] == "Message")


def test_conformance_corpus_is_complete() -> None:
    assert len(CONFORMANCE) == 416


@pytest.mark.parametrize("path", CONFORMANCE, ids=lambda p: p.stem)
def test_conformance_file_reads_expected_messages(path: Path) -> None:
    try:
        with open_bag(path) as reader:
            got = sum(1 for _ in reader.messages())
    except PipelineError as err:
        # a clean rejection is allowed (it must name the file); anything else fails the test
        assert path.name in str(err)
        return
    assert got == _expected_messages(path)


def _mcap_own_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, payload) of every message, as mcap's own streaming reader gives them."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out = []
    with path.open("rb") as fh:
        for rec in StreamReader(fh).records:
            if isinstance(rec, Channel):
                topics.setdefault(rec.id, rec.topic)
            elif isinstance(rec, Message):
                out.append((topics[rec.channel_id], rec.log_time, bytes(rec.data)))
    return out


def test_chunks_broken_up_here_give_mcaps_own_messages() -> None:
    # the reader breaks chunks up itself (chunk_records); every chunked conformance file
    # must give the messages of mcap's own loop, byte for byte and in the same order
    checked = 0
    for path in CONFORMANCE:
        if "ch" not in path.stem.split("-"):
            continue
        try:
            want = _mcap_own_messages(path)
        except Exception:
            continue  # a file mcap's reader cannot stream is covered by the tests above
        with open_bag(path) as reader:
            got = [(m.topic, m.log_time_ns, bytes(m.data)) for m in reader.messages()]
        assert got == want, path.name
        checked += 1
    assert checked >= 100


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compressed_chunks_give_mcaps_own_messages(compression: str, tmp_path: Path) -> None:
    # the conformance files' chunks are all uncompressed; small chunks: many per file
    from io_bags import Drive, write_mcap

    src = write_mcap(tmp_path / "d.mcap", Drive(n_scans=30), compression=compression,
                     chunk_size=4096)  # fmt: skip
    with open_bag(src) as reader:
        got = [(m.topic, m.log_time_ns, bytes(m.data)) for m in reader.messages()]
        assert reader.warnings == []
    assert got == _mcap_own_messages(src)
    assert len(got) > 30


def test_chunk_records_refuses_an_unknown_compression_and_a_record_past_its_chunk(
    tmp_path: Path,
) -> None:
    from mcap.records import Chunk

    from pipeline.io.readers.mcap_file import chunk_records

    chunk = Chunk(
        message_start_time=0, message_end_time=0, uncompressed_size=0, uncompressed_crc=0,
        compression="brotli", data=b"",
    )  # fmt: skip
    with pytest.raises(ValueError, match="brotli"):
        chunk_records(chunk)
    # a record whose length runs past its chunk's end
    bad = Chunk(
        message_start_time=0, message_end_time=0, uncompressed_size=9, uncompressed_crc=0,
        compression="", data=bytes([0x05]) + (1000).to_bytes(8, "little"),
    )  # fmt: skip
    with pytest.raises(ValueError, match="past the end"):
        chunk_records(bad)


def test_conformance_corpus_reads_without_rejections() -> None:
    # stronger than the per-file rule: today every conformance file streams completely
    rejected = []
    for path in CONFORMANCE:
        try:
            with open_bag(path) as reader:
                for _ in reader.messages():
                    pass
        except PipelineError:
            rejected.append(path.name)
    assert rejected == []


@pytest.mark.parametrize(
    ("rel", "fmt"),
    [
        ("rosbagjs-fixtures/example.bag", BagFormat.ROS1),
        ("pointcloudset-test-mcap/test.mcap", BagFormat.MCAP),
        ("rosbag2-tests/talker_sqlite3", BagFormat.ROS2),
        ("rosbag2-tests/wbag_mcap_split", BagFormat.ROS2),
        ("nebula-vlp16", BagFormat.ROS2),
    ],
)
def test_detect_format(rel: str, fmt: BagFormat) -> None:
    assert detect_format(REAL / rel)[0] is fmt


def test_detect_errors(tmp_path: Path) -> None:
    with pytest.raises(InputNotFoundError, match="no such file or folder"):
        detect_format(tmp_path / "nope.bag")
    with pytest.raises(BagFormatError, match=r"empty-file.bag: the file is empty \(0 bytes\)"):
        detect_format(REAL / "rosbagjs-fixtures" / "empty-file.bag")
    text = tmp_path / "notes.bag"
    text.write_text("hello, not a bag")
    with pytest.raises(BagFormatError, match=r"notes\.bag: not a bag"):
        detect_format(text)
    with pytest.raises(
        BagFormatError, match=r"without metadata\.yaml and with 4 \.db3/\.mcap files"
    ):
        detect_format(REAL / "rosbag2-tests" / "standalone_mcap")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagFormatError, match=r"no \.db3/\.mcap files"):
        detect_format(tmp_path / "empty_dir")


@pytest.mark.parametrize("name", ["example.bag", "example-bz2.bag", "example-lz4.bag"])
def test_rosbagjs_compressed_bags_read_alike(name: str) -> None:
    with open_bag(REAL / "rosbagjs-fixtures" / name) as r:
        assert r.topics["/tf"].msgtype == "tf/msg/tfMessage"
        assert r.topics["/turtle1/cmd_vel"].msgcount == 357
        msgs = list(r.messages(["/turtle1/cmd_vel"]))
        assert len(msgs) == 357
        twist = r.deserialize(msgs[0])
        assert hasattr(twist, "linear")


def test_unsorted_chunks_yield_time_order() -> None:
    with open_bag(REAL / "rosbagjs-fixtures" / "example-unsorted-chunks.bag") as r:
        stamps = [m.log_time_ns for m in r.messages()]
    assert len(stamps) == 3
    assert stamps == sorted(stamps)


def test_no_messages_bag_has_no_topics() -> None:
    with open_bag(REAL / "rosbagjs-fixtures" / "no-messages.bag") as r:
        assert sum(t.msgcount for t in r.topics.values()) == 0
        assert list(r.messages()) == []


@pytest.mark.parametrize(
    ("rel", "counts"),
    [
        ("rosbag2-tests/talker_sqlite3", {"/topic": 10}),
        ("rosbag2-tests/talker_mcap", {"/topic": 10, "/rosout": 10}),
        ("rosbag2-tests/cdr_test_sqlite3", {"/array_topic": 4, "/test_topic": 3}),
        ("rosbag2-tests/topics_and_service_events_mcap", {"/test_topic1": 1}),
        ("rosbag2-tests/standalone_mcap/test_bag_for_seek_0.mcap", {"topic1": 5}),
    ],
)
def test_rosbag2_bags_stream_their_messages(rel: str, counts: dict[str, int]) -> None:
    with open_bag(REAL / rel) as r:
        for topic, n in counts.items():
            msgs = list(r.messages([topic]))
            assert len(msgs) == n
            r.deserialize(msgs[0])  # the log's own definitions decode it


@pytest.mark.parametrize(
    ("rel", "topic"),
    [
        ("rosbag2-tests/topics_and_service_events_mcap", "/test_service1/_service_event"),
        ("rosbag2-tests/standalone_mcap/only_services.mcap", "/add_two_ints/_service_event"),
    ],
)
def test_service_schemas_are_a_clean_types_error(rel: str, topic: str) -> None:
    # service events carry a .srv text (request --- response) as their schema
    with open_bag(REAL / rel) as r:
        msg = next(iter(r.messages([topic])))
        with pytest.raises(MissingTypesError, match=r"_Event does not parse"):
            r.deserialize(msg)


def test_split_bag_reads_all_files() -> None:
    root = REAL / "rosbag2-tests" / "wbag_mcap_split"
    with open_bag(root) as r:
        assert len(r.content_files()) == 6  # metadata + 5 storage files
        counted: dict[str, int] = {}
        for m in r.messages():
            counted[m.topic] = counted.get(m.topic, 0) + 1
    # against what the five files' own summaries say, read with the mcap library
    from mcap.reader import make_reader

    expected: dict[str, int] = {}
    files = sorted(root.glob("*.mcap"))
    assert len(files) == 5
    for f in files:
        with f.open("rb") as fh:
            summary = make_reader(fh).get_summary()
            assert summary is not None and summary.statistics is not None
            for cid, n in summary.statistics.channel_message_counts.items():
                topic = summary.channels[cid].topic
                expected[topic] = expected.get(topic, 0) + n
    assert counted == expected and sum(counted.values()) == 6074


def test_wrong_serialization_format_is_rejected() -> None:
    with pytest.raises(BagFormatError, match=r"unknown serialization format.*wrong_format"):
        open_bag(REAL / "rosbag2-tests" / "wrong_rmw_test_mcap")


def test_nebula_velodyne_types_are_built_in_and_a_msg_dir_still_loads(tmp_path: Path) -> None:
    bag = REAL / "nebula-vlp16"
    with open_bag(bag) as r:  # the bag lacks the definitions; drift-data ships velodyne_msgs
        assert len(r.deserialize(next(iter(r.messages()))).packets) > 0
    pkg = tmp_path / "velodyne_msgs" / "msg"
    pkg.mkdir(parents=True)
    for name, text in VELODYNE_MSGS.items():
        (pkg / name).write_text(text)
    with open_bag(bag, msg_dir=tmp_path) as r:
        scans = [r.deserialize(m) for m in r.messages()]
    assert len(scans) == 4
    assert all(len(s.packets) > 0 and s.packets[0].data.shape == (1206,) for s in scans)


def test_bad_msg_dir(tmp_path: Path) -> None:
    with open_bag(REAL / "nebula-vlp16", msg_dir=tmp_path / "missing") as r:
        msg = next(iter(r.messages()))
        with pytest.raises(InputNotFoundError, match="--msg-dir is not a folder"):
            r.deserialize(msg)
    bad = tmp_path / "velodyne_msgs" / "msg"
    bad.mkdir(parents=True)
    (bad / "VelodyneScan.msg").write_text("this is } not a msg {{\n")
    with open_bag(REAL / "nebula-vlp16", msg_dir=tmp_path) as r:
        msg = next(iter(r.messages()))
        with pytest.raises(
            MissingTypesError,
            match=r"cannot parse message definition|do not load|uses a type with no definition",
        ):
            r.deserialize(msg)


def test_ros1_profile_mcap_decodes_with_embedded_schema() -> None:
    with open_bag(REAL / "pointcloudset-test-mcap" / "test.mcap") as r:
        assert r.format is BagFormat.MCAP
        t = r.topics["/os1_cloud_node/points"]
        assert (t.msgtype, t.msgcount, t.encoding) == ("sensor_msgs/msg/PointCloud2", 2, "ros1")
        cloud = r.deserialize(next(iter(r.messages([t.name]))))
    assert (cloud.width, cloud.height, cloud.point_step) == (2048, 64, 48)


def test_truncated_mcap_yields_prefix_with_warning(tmp_path: Path) -> None:
    src = (REAL / "pointcloudset-test-mcap" / "test.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src[: len(src) * 2 // 3])
    with open_bag(cut) as r:
        n = sum(1 for _ in r.messages())
        assert 0 < n < 273
        assert any("truncated or corrupt" in w for w in r.warnings)


def test_truncated_ros1_bag_yields_its_readable_prefix(tmp_path: Path) -> None:
    """A real ROS1 bag cut short has no index: it is read front to back, and every message
    before the cut comes out (more for a later cut), each one of the whole bag's."""
    src = (REAL / "rosbagjs-fixtures" / "example.bag").read_bytes()
    with open_bag(REAL / "rosbagjs-fixtures" / "example.bag") as r:
        whole = {(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()}
    assert len(whole) == 8647
    got = []
    for frac in (0.3, 0.5, 0.8):
        cut = tmp_path / f"cut{frac}.bag"
        cut.write_bytes(src[: int(len(src) * frac)])
        with open_bag(cut) as r:
            msgs = [(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()]
            assert sum(t.msgcount for t in r.topics.values()) == len(msgs)
            assert any("readable prefix" in w and "index" in w for w in r.warnings)
        assert set(msgs) <= whole
        got.append(len(msgs))
    assert 0 < got[0] < got[1] < got[2] < len(whole)


def test_ros1_bag_cut_before_its_first_message_is_a_format_error(tmp_path: Path) -> None:
    src = (REAL / "rosbagjs-fixtures" / "example.bag").read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(src[:200])
    with (
        pytest.raises(BagFormatError, match=r"cut\.bag: cannot read the ROS1 bag.*reindex"),
        open_bag(cut) as r,
    ):
        list(r.messages())


def test_damaged_bag_storage_files_are_read_in_recording_order(tmp_path: Path) -> None:
    """When rosbags cannot open a split bag, its files are read in metadata.yaml's order,
    else by name with numbers as numbers (``_2`` before ``_10``), not as strings."""
    from pipeline.io.readers.rosbag2 import _recording_order

    files = [tmp_path / n for n in ("b_10.db3", "b_2.db3", "b_1.db3")]
    assert [p.name for p in _recording_order(tmp_path, files)] == ["b_1.db3", "b_2.db3", "b_10.db3"]
    (tmp_path / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  relative_file_paths: [b_10.db3, b_1.db3]\n"
    )
    assert [p.name for p in _recording_order(tmp_path, files)] == ["b_10.db3", "b_1.db3", "b_2.db3"]
