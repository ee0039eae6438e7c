"""The remaining error paths of the readers and extraction, each with its message."""

from __future__ import annotations

import shutil
from typing import TYPE_CHECKING

import pytest
from io_bags import REAL, Drive, write_mcap
from mcap.writer import Writer as McapWriter
from rosbags.typesys import Stores, get_typestore

from pipeline.errors import BagFormatError, InputNotFoundError, MissingDataError
from pipeline.io.commands import resolve_bags
from pipeline.io.extract import ExtractConfig, extract_bag
from pipeline.io.readers import open_bag
from pipeline.io.readers.mcap_file import MAGIC

if TYPE_CHECKING:
    from pathlib import Path


def _cloud_mcap(path: Path, encoding: str, payload: bytes) -> Path:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    text, _ = ts.generate_msgdef("sensor_msgs/msg/PointCloud2", ros_version=2)
    with path.open("wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros2", library="drift-tests")
        sid = w.register_schema("sensor_msgs/msg/PointCloud2", "ros2msg", text.encode())
        cid = w.register_channel("/points", encoding, sid)
        for t in range(3):
            w.add_message(cid, log_time=t, data=payload, publish_time=t)
        w.finish()
    return path


def test_mcap_with_garbage_after_magic(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(MAGIC + b"\xff" * 7)
    with pytest.raises(BagFormatError, match=r"bad\.mcap: not a readable MCAP file"):
        open_bag(bad)


def test_unknown_message_encoding_is_rejected(tmp_path: Path) -> None:
    bag = _cloud_mcap(tmp_path / "json.mcap", "json", b"{}")
    with pytest.raises(BagFormatError, match=r"/points uses unknown serialization format 'json'"):
        extract_bag(bag, tmp_path / "out", ExtractConfig())
    with open_bag(bag) as r:
        msg = next(iter(r.messages()))
        with pytest.raises(BagFormatError, match=r"unknown serialization format 'json'"):
            r.deserialize(msg)


def test_all_scans_corrupt_is_missing_data(tmp_path: Path) -> None:
    bag = _cloud_mcap(tmp_path / "junk.mcap", "cdr", b"\x00\x01\x00\x00" + b"\x07" * 5)
    with (
        open_bag(bag) as r,
        pytest.raises(BagFormatError, match=r"PointCloud2 message does not decode"),
    ):
        r.deserialize(next(iter(r.messages())))
    with pytest.raises(
        MissingDataError, match=r"no scan of /points could be decoded \(3 read, 3 corrupt\)"
    ):
        extract_bag(bag, tmp_path / "out", ExtractConfig())
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_damaged_rosbag2_metadata(tmp_path: Path) -> None:
    bag = tmp_path / "talker"
    shutil.copytree(REAL / "rosbag2-tests" / "talker_sqlite3", bag)
    meta = bag / "metadata.yaml"
    meta.chmod(0o644)
    meta.write_text("rosbag2_bagfile_information: {version: 5}\n")
    # rosbags cannot open it; the intact sqlite3 storage is read row by row instead
    with open_bag(REAL / "rosbag2-tests" / "talker_sqlite3") as whole:
        want = {t.name: t.msgcount for t in whole.topics.values()}
        first = [(m.topic, m.log_time_ns, bytes(m.data)) for m in whole.messages()]
    with open_bag(bag) as r:
        assert {t.name: t.msgcount for t in r.topics.values()} == want
        got = [(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()]
        assert sorted(got) == sorted(first)
        assert any("read row by row" in w for w in r.warnings)
        assert not any("readable prefix" in w for w in r.warnings)  # nothing was lost
    for db in bag.glob("*.db3"):
        db.write_bytes(b"")
    with pytest.raises(BagFormatError, match=r"talker: cannot read the ROS2 bag"):
        open_bag(bag)


def test_corrupt_ros1_chunk(tmp_path: Path) -> None:
    data = bytearray((REAL / "rosbagjs-fixtures" / "example-lz4.bag").read_bytes())
    # overwrite compressed chunk bytes well inside the data section; the index stays intact
    start = len(data) // 3
    data[start : start + 4096] = b"\xa5" * 4096
    bad = tmp_path / "bad-lz4.bag"
    bad.write_bytes(bytes(data))
    with (
        pytest.raises(BagFormatError, match=r"bad-lz4\.bag: cannot read the ROS1 bag"),
        open_bag(bad) as r,
    ):
        for _ in r.messages():
            pass


def test_odom_override_not_in_log(tmp_path: Path) -> None:
    bag = write_mcap(tmp_path / "d.mcap", Drive(n_scans=1, n_odom=2), "ros2")
    with pytest.raises(
        MissingDataError, match=r"--odom-topic /nope is not in the log; pass --odom-topic"
    ):
        extract_bag(bag, tmp_path / "out", ExtractConfig(odom_topic="/nope"))


def test_msg_dir_must_exist(tmp_path: Path) -> None:
    bag = write_mcap(tmp_path / "d.mcap", Drive(n_scans=1, n_odom=2), "ros2")
    with pytest.raises(InputNotFoundError, match=r"nowhere: --msg-dir is not a folder"):
        extract_bag(bag, tmp_path / "out", ExtractConfig(msg_dir=str(tmp_path / "nowhere")))


def test_resolve_bags_errors(tmp_path: Path) -> None:
    p = tmp_path / "params.yaml"
    with pytest.raises(InputNotFoundError, match=r"'bags:' must be a list"):
        resolve_bags([], {"bags": {"a": 1}}, p)
    with pytest.raises(InputNotFoundError, match=r"no bag matches"):
        resolve_bags([], {}, p)
    assert resolve_bags([], {"bags": str(REAL / "rosbagjs-fixtures" / "example*.bag")}, p)


def test_a_ros1_index_that_trips_an_assertion_falls_back_to_reading_front_to_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """rosbags asserts on some damaged index records (``assert size == count * 12``);
    bench/fuzz.py hit it with a repeated block in three ROS1 bags. The bag is then read
    record by record, with a warning that names the failure; with its records damaged
    too, it is exit 4 with the bag named, not a traceback."""
    import rosbags.rosbag1

    def damaged(self: object) -> None:
        raise AssertionError

    bag = tmp_path / "x.bag"
    shutil.copyfile(REAL / "rosbagjs-fixtures" / "example-lz4.bag", bag)
    monkeypatch.setattr(rosbags.rosbag1.Reader, "open", damaged)
    with open_bag(bag) as r:
        assert sum(1 for _ in r.messages()) == 8647
        assert any("AssertionError" in w and "front to back" in w for w in r.warnings)
    data = bytearray(bag.read_bytes())
    data[13:60] = b"\xff" * 47  # the bag header record, past the magic line
    bag.write_bytes(bytes(data))
    with pytest.raises(
        BagFormatError, match=r"x\.bag: cannot read the ROS1 bag \(AssertionError\)"
    ):
        open_bag(bag)
