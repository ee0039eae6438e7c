"""Small bags written with rosbags' and mcap's writers: one tiny drive in six formats."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

REAL = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real"

LIDAR = "/velodyne_points"
ODOM = "/odometry/filtered"
NS = 1_000_000_000
T0 = 1_700_000_000 * NS


@dataclass(frozen=True)
class Drive:
    """What the tiny bags contain, to compare extraction against."""

    n_scans: int = 4
    points: int = 50
    n_odom: int = 20
    n_nan: int = 3  # NaN points per scan


def _time(ts: Any, ns: int) -> Any:
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)


def _header(ts: Any, ns: int, frame: str, ros1: bool) -> Any:
    cls = ts.types["std_msgs/msg/Header"]
    if ros1:
        return cls(seq=0, stamp=_time(ts, ns), frame_id=frame)
    return cls(stamp=_time(ts, ns), frame_id=frame)


def cloud_points(i: int, drive: Drive) -> np.ndarray:
    """The structured points of scan ``i`` (x, y, z, intensity f32, ring u16, time f32)."""
    rng = np.random.default_rng(i)
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    pts = np.zeros(drive.points, dtype=dt)
    pts["x"] = rng.uniform(-10, 10, drive.points)
    pts["y"] = rng.uniform(-10, 10, drive.points)
    pts["z"] = rng.uniform(-1, 2, drive.points)
    pts["intensity"] = rng.uniform(0, 100, drive.points)
    pts["ring"] = rng.integers(0, 16, drive.points)
    pts["time"] = np.linspace(0, 0.099, drive.points)
    pts["x"][: drive.n_nan] = np.nan
    return pts


def messages(ts: Any, ros1: bool, drive: Drive) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, log_time_ns, message) of the tiny drive, in time order."""
    out: list[tuple[str, str, int, Any]] = []
    fld = ts.types["sensor_msgs/msg/PointField"]
    fields = [
        fld(name=n, offset=o, datatype=d, count=1)
        for n, o, d in (
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("intensity", 16, 7),
            ("ring", 20, 4),
            ("time", 24, 7),
        )
    ]
    tfm = ts.types["tf2_msgs/msg/TFMessage"]
    trs = ts.types["geometry_msgs/msg/TransformStamped"]
    tr = ts.types["geometry_msgs/msg/Transform"]
    v3 = ts.types["geometry_msgs/msg/Vector3"]
    q = ts.types["geometry_msgs/msg/Quaternion"]
    static = tfm(
        transforms=[
            trs(
                header=_header(ts, T0, "base_link", ros1),
                child_frame_id="velodyne",
                transform=tr(
                    translation=v3(x=0.1, y=0.0, z=0.7), rotation=q(x=0.0, y=0.0, z=0.0, w=1.0)
                ),
            )
        ]
    )
    out.append(("/tf_static", "tf2_msgs/msg/TFMessage", T0, static))
    for k in range(drive.n_odom):
        t = T0 + k * NS // 50
        x, yaw = 0.02 * k, 0.01 * k
        qz, qw = float(np.sin(yaw / 2)), float(np.cos(yaw / 2))
        pose = ts.types["geometry_msgs/msg/Pose"](
            position=ts.types["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
            orientation=q(x=0.0, y=0.0, z=qz, w=qw),
        )
        cov = np.zeros(36, dtype=np.float64)
        twist = ts.types["geometry_msgs/msg/Twist"](
            linear=v3(x=1.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.5)
        )
        odom = ts.types["nav_msgs/msg/Odometry"](
            header=_header(ts, t, "odom", ros1),
            child_frame_id="base_link",
            pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
        )
        out.append((ODOM, "nav_msgs/msg/Odometry", t, odom))
        tfmsg = tfm(
            transforms=[
                trs(
                    header=_header(ts, t, "odom", ros1),
                    child_frame_id="base_link",
                    transform=tr(
                        translation=v3(x=x, y=0.0, z=0.0), rotation=q(x=0.0, y=0.0, z=qz, w=qw)
                    ),
                )
            ]
        )
        out.append(("/tf", "tf2_msgs/msg/TFMessage", t, tfmsg))
    for i in range(drive.n_scans):
        t = T0 + i * NS // 10 + 1
        pts = cloud_points(i, drive)
        pc = ts.types["sensor_msgs/msg/PointCloud2"](
            header=_header(ts, t, "velodyne", ros1),
            height=1,
            width=drive.points,
            fields=fields,
            is_bigendian=False,
            point_step=32,
            row_step=32 * drive.points,
            data=np.frombuffer(pts.tobytes(), dtype=np.uint8),
            is_dense=False,
        )
        out.append((LIDAR, "sensor_msgs/msg/PointCloud2", t, pc))
    out.sort(key=lambda m: m[2])
    return out


def ros1_store() -> Any:
    """The noetic typestore plus tf2_msgs/TFMessage, which it does not ship."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in ts.fielddefs:
        ts.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    return ts


def write_ros1(path: Path, drive: Drive, compression: str | None = None) -> Path:
    ts = ros1_store()
    w = Writer1(path)
    if compression:
        w.set_compression(getattr(Writer1.CompressionFormat, compression.upper()))
    with w:
        conns: dict[str, Any] = {}
        for topic, typ, t, msg in messages(ts, True, drive):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(msg, typ))
    return path


def write_ros2(path: Path, drive: Drive, storage: str = "sqlite3") -> Path:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer2(path, version=8, storage_plugin=plugin) as w:
        conns: dict[str, Any] = {}
        for topic, typ, t, msg in messages(ts, False, drive):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ts.serialize_cdr(msg, typ))
    return path


def write_mcap(
    path: Path,
    drive: Drive,
    profile: str = "ros2",
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
) -> Path:
    """A standalone MCAP of the drive; ``compression`` none, lz4 or zstd (mcap's default)."""
    ros1 = profile == "ros1"
    ts = ros1_store() if ros1 else get_typestore(Stores.ROS2_HUMBLE)
    kind = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
    with path.open("wb") as fh:
        w = McapWriter(fh, chunk_size=chunk_size, compression=kind[compression])
        w.start(profile=profile, library="drift-tests")
        chans: dict[str, int] = {}
        for topic, typ, t, msg in messages(ts, ros1, drive):
            if topic not in chans:
                text, _ = ts.generate_msgdef(typ, ros_version=1 if ros1 else 2)
                name = typ.replace("/msg/", "/") if ros1 else typ
                sid = w.register_schema(name, "ros1msg" if ros1 else "ros2msg", text.encode())
                chans[topic] = w.register_channel(topic, "ros1" if ros1 else "cdr", sid)
            data = ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ)
            w.add_message(chans[topic], log_time=t, data=bytes(data), publish_time=t)
        w.finish()
    return path


FORMATS = ("ros1", "ros1-lz4", "ros2-sqlite3", "ros2-mcap", "mcap-ros2", "mcap-ros1")


def write_bag(kind: str, root: Path, drive: Drive) -> Path:
    """Write the tiny drive as ``kind`` (one of :data:`FORMATS`) under ``root``."""
    if kind == "ros1":
        return write_ros1(root / "drive.bag", drive)
    if kind == "ros1-lz4":
        return write_ros1(root / "drive.bag", drive, "lz4")
    if kind == "ros2-sqlite3":
        return write_ros2(root / "drive", drive, "sqlite3")
    if kind == "ros2-mcap":
        return write_ros2(root / "drive", drive, "mcap")
    if kind == "mcap-ros2":
        return write_mcap(root / "drive.mcap", drive, "ros2")
    return write_mcap(root / "drive.mcap", drive, "ros1")
