"""Write one stream of messages to every requested bag layout at once.

Each message is built once as a ROS 2 object and serialized once to CDR; the
ROS 1 bytes come from rosbags' byte-level CDR -> ROS 1 conversion, so all four
files hold exactly the same stamps and payload values.

- ``bag``: ROS 1 bag v2.0 (rosbags.rosbag1.Writer), md5sums and msgdefs of ROS 1 Noetic;
- ``ros2_sqlite3`` / ``ros2_mcap``: rosbag2 folders (rosbags.rosbag2.Writer);
- ``mcap``: a standalone MCAP file (the ``mcap`` package's writer), ros2 profile, cdr
  messages, with every schema embedded as ``ros2msg`` text.
"""

from __future__ import annotations

import shutil
from typing import TYPE_CHECKING, Any, Literal

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

if TYPE_CHECKING:
    from pathlib import Path
    from types import TracebackType

    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

ROSBAG2_VERSION: Literal[9] = 9
TF_STATIC = "/tf_static"

# (topic, ROS 2 message type) of everything the simulated Husky records
TOPICS: dict[str, str] = {
    "/velodyne_points": "sensor_msgs/msg/PointCloud2",
    "/odometry/filtered": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    "/cmd_vel": "geometry_msgs/msg/Twist",
}

_LATCHED_QOS = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)
_LATCHED_QOS_YAML = (
    "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n"
    "  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n"
    "  avoid_ros_namespace_conventions: false"
)


def ros2_store() -> Typestore:
    return get_typestore(Stores.ROS2_HUMBLE)


def ros1_store() -> Typestore:
    """ROS 1 Noetic types plus tf2_msgs/TFMessage, which rosbags' Noetic store lacks."""
    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    return store


def bag_paths(out: Path, stem: str) -> dict[str, Path]:
    """Where each format of world ``stem`` lives in ``out``."""
    return {
        "bag": out / f"{stem}.bag",
        "ros2_sqlite3": out / f"{stem}_ros2_sqlite3",
        "ros2_mcap": out / f"{stem}_ros2_mcap",
        "mcap": out / f"{stem}.mcap",
    }


class MultiBagWriter:
    """Writes the same CDR messages to each format under a staging folder.

    On :meth:`commit` every finished file or folder is renamed into place, so a
    reader never sees half a bag. Use as a context manager; an exception aborts
    and removes the staging folder.
    """

    def __init__(
        self, staging: Path, final: dict[str, Path], formats: tuple[str, ...], mcap_compression: str
    ) -> None:
        self.staging = staging
        self.final = {f: final[f] for f in formats}
        self.formats = formats
        self.store2 = ros2_store()
        self.store1 = ros1_store()
        self.counts: dict[str, int] = dict.fromkeys(TOPICS, 0)
        self._ros1: Ros1Writer | None = None
        self._ros2: dict[str, Ros2Writer] = {}
        self._mcap: McapWriter | None = None
        self._mcap_fh: Any = None
        self._conn1: dict[str, Connection] = {}
        self._conn2: dict[str, dict[str, Connection]] = {}
        self._chan: dict[str, int] = {}
        self._mcap_compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[mcap_compression]

    def _stage(self, fmt: str) -> Path:
        return self.staging / self.final[fmt].name

    def __enter__(self) -> MultiBagWriter:
        self.staging.mkdir(parents=True, exist_ok=True)
        if "bag" in self.formats:
            self._ros1 = Ros1Writer(self._stage("bag"))
            self._ros1.open()
            for topic, msgtype in TOPICS.items():
                self._conn1[topic] = self._ros1.add_connection(
                    topic,
                    msgtype,
                    typestore=self.store1,
                    callerid="/husky_sim",
                    latching=1 if topic == TF_STATIC else None,
                )
        for fmt, plugin in (
            ("ros2_sqlite3", StoragePlugin.SQLITE3),
            ("ros2_mcap", StoragePlugin.MCAP),
        ):
            if fmt not in self.formats:
                continue
            w = Ros2Writer(self._stage(fmt), version=ROSBAG2_VERSION, storage_plugin=plugin)
            w.open()
            self._ros2[fmt] = w
            self._conn2[fmt] = {
                topic: w.add_connection(
                    topic,
                    msgtype,
                    typestore=self.store2,
                    offered_qos_profiles=[_LATCHED_QOS] if topic == TF_STATIC else [],
                )
                for topic, msgtype in TOPICS.items()
            }
        if "mcap" in self.formats:
            self._mcap_fh = self._stage("mcap").open("wb")
            self._mcap = McapWriter(self._mcap_fh, compression=self._mcap_compression)
            self._mcap.start(profile="ros2", library="drift-data simulate")
            schemas: dict[str, int] = {}
            for topic, msgtype in TOPICS.items():
                if msgtype not in schemas:
                    text, _ = self.store2.generate_msgdef(msgtype, ros_version=2)
                    schemas[msgtype] = self._mcap.register_schema(msgtype, "ros2msg", text.encode())
                meta = {"offered_qos_profiles": _LATCHED_QOS_YAML} if topic == TF_STATIC else {}
                self._chan[topic] = self._mcap.register_channel(
                    topic, "cdr", schemas[msgtype], meta
                )
        return self

    def write(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Serialize ``msg`` (a ROS 2 typestore object) once and write it everywhere."""
        msgtype = TOPICS[topic]
        cdr = self.store2.serialize_cdr(msg, msgtype)
        if self._ros1 is not None:
            self._ros1.write(self._conn1[topic], log_time_ns, self.store2.cdr_to_ros1(cdr, msgtype))
        for fmt, w in self._ros2.items():
            w.write(self._conn2[fmt][topic], log_time_ns, cdr)
        if self._mcap is not None:
            self._mcap.add_message(self._chan[topic], log_time_ns, bytes(cdr), log_time_ns)
        self.counts[topic] += 1

    def _close(self) -> None:
        if self._ros1 is not None:
            self._ros1.close()
            self._ros1 = None
        for w in self._ros2.values():
            w.close()
        self._ros2 = {}
        if self._mcap is not None:
            self._mcap.finish()
            self._mcap_fh.close()
            self._mcap = None

    def commit(self) -> list[Path]:
        """Close every writer and move the finished bags into place."""
        self._close()
        written = []
        for fmt, target in self.final.items():
            src = self._stage(fmt)
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
            src.replace(target)
            written.append(target)
        return written

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            if self._ros1 is not None:
                self._ros1.abort()
            for w in self._ros2.values():
                w.abort()
            if self._mcap_fh is not None:
                self._mcap_fh.close()
        shutil.rmtree(self.staging, ignore_errors=True)
