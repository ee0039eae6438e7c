"""LiDAR packet messages: Velodyne (``velodyne-decoder``) and Ouster (``ouster-sdk``) decoded;
other makers' packets named with the decoder to use.

Velodyne drivers record ``velodyne_msgs/VelodyneScan`` (one revolution of raw 1206-byte
UDP packets per message) rather than PointCloud2. :class:`VelodyneDecoder` turns one
such message into the same :class:`~pipeline.io.pointcloud2.Cloud` a PointCloud2 gives
(x, y, z, intensity, ring, per-point time since the scan stamp), so ``scans.parquet`` does
not tell the two apart; the manifest records what was decoded and how.

The sensor model comes from the packets (the factory bytes) unless ``--lidar-model``
names it; the calibration is velodyne-decoder's bundled one for that model unless
``--calibration FILE`` (a ROS ``velodyne_pointcloud`` calibration YAML) is given.

Ouster drivers record one ``PacketMsg`` per UDP packet (16 columns each) on a
``lidar_packets`` topic, and the sensor's metadata JSON on a ``metadata`` topic.
:class:`OusterDecoder` batches packets into frames with ouster-sdk and turns each whole
frame into the same Cloud (ring = beam row, per-point time from the column timestamps).
The packets carry no ROS header and the sensor clock is its own, so a scan's stamp is
the bag's log time of the frame's first valid packet, and ``t_offset`` the column time
since that packet's first column. The metadata is the bag's (first message of its
metadata topic) unless ``--sensor-metadata FILE`` gives it.

Packet types of other makers are refused with the type and the maintained decoder to
use (:data:`OTHER_PACKETS`).
"""

from __future__ import annotations

from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import BagFormatError, InputNotFoundError, MissingDataError, UsageError
from pipeline.io.pointcloud2 import Cloud

VELODYNE_SCAN = "velodyne_msgs/msg/VelodyneScan"
VELODYNE_PACKET = "velodyne_msgs/msg/VelodynePacket"
NS_PER_S = 1_000_000_000

#: ROS 2 definitions of the Velodyne packet messages (velodyne_msgs), for bags that do
#: not embed them (rosbag2 sqlite3 bags usually do not)
VELODYNE_MSGS = {
    VELODYNE_PACKET: "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    VELODYNE_SCAN: "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
}

#: Ouster driver packet messages (``uint8[] buf``, no header): lidar and IMU packets share
#: the type, told apart by topic name; the sensor metadata JSON is a std_msgs/String topic
OUSTER_PACKETS = ("ouster_ros/msg/PacketMsg", "ouster_sensor_msgs/msg/PacketMsg")
STRING = "std_msgs/msg/String"
#: the frame Ouster points are given in (ouster-sdk's XYZLut: the sensor frame)
OUSTER_FRAME = "os_sensor"

#: packet types we do not decode: maker, and what to use instead
OTHER_PACKETS = {
    "pandar_msgs/msg/PandarScan": (
        "Hesai",
        "HesaiLidar_ROS_2.0 (replay the packets, record its PointCloud2)",
    ),
    "hesai_ros_driver/msg/UdpFrame": (
        "Hesai",
        "HesaiLidar_ROS_2.0 (replay the packets, record its PointCloud2)",
    ),
    "rslidar_msgs/msg/RslidarScan": (
        "RoboSense",
        "rslidar_sdk (replay the packets, record its PointCloud2)",
    ),
    "rslidar_msg/msg/RslidarPacket": (
        "RoboSense",
        "rslidar_sdk (replay the packets, record its PointCloud2)",
    ),
    "livox_ros_driver2/msg/CustomMsg": (
        "Livox",
        "livox_ros_driver2 with xfer_format 0 (PointCloud2)",
    ),
}


def packet_refusal(msgtype: str, topic: str, where: Path) -> MissingDataError | None:
    """The error for a topic of a packet type we cannot decode, or None."""
    if msgtype not in OTHER_PACKETS:
        return None
    maker, use = OTHER_PACKETS[msgtype]
    return MissingDataError(
        f"{where}: {topic} holds {maker} packets ({msgtype}), which drift-data does not "
        f"decode yet; convert them to PointCloud2 with {use}, then extract that"
    )


class VelodyneDecoder:
    """Decode VelodyneScan messages of one topic (one decoder per bag: it keeps the
    detected model between messages).

    Args:
        model: a velodyne-decoder model name (``VLP16``, ``VLP32C``, ``HDL32E``,
            ``VLS128`` …); None: detected from the packets.
        calibration: a calibration YAML; None: the bundled one for the model.
    """

    def __init__(self, model: str | None = None, calibration: Path | None = None) -> None:
        import velodyne_decoder as vd

        self._vd = vd
        kwargs: dict[str, Any] = {}
        if model is not None:
            names = list(vd.Model.__members__)
            if model not in names:
                raise UsageError(
                    f"--lidar-model {model}: not a Velodyne model velodyne-decoder knows; "
                    f"use one of {', '.join(names)}"
                )
            kwargs["model"] = vd.Model[model]
        if calibration is not None:
            if not Path(calibration).is_file():
                raise InputNotFoundError(
                    f"{calibration}: --calibration file not found; pass a velodyne calibration YAML"
                )
            try:
                kwargs["calibration"] = vd.Calibration.read(str(calibration))
            except Exception as err:  # the C++ parser raises several types
                raise UsageError(
                    f"{calibration}: not a Velodyne calibration YAML ({err}); pass the "
                    "velodyne_pointcloud calibration file of the sensor"
                ) from err
        self.model_asked = model
        self.calibration = str(calibration) if calibration is not None else None
        self._decoder = vd.ScanDecoder(vd.Config(**kwargs))

    def decode(self, msg: Any) -> tuple[int, Cloud]:
        """One VelodyneScan → (scan stamp in ns, its points).

        The scan stamp is the message header's; each point's ``t_offset`` is its firing
        time minus that stamp, in seconds.
        """
        vd = self._vd
        packets = vd.PacketVector()
        for p in msg.packets:
            stamp = float(p.stamp.sec) + float(p.stamp.nanosec) * 1e-9
            packets.append(vd.VelodynePacket(stamp, np.asarray(p.data, dtype=np.uint8).tobytes()))
        if len(packets) == 0:
            raise BagFormatError("a VelodyneScan with no packets")
        try:
            scan_stamp, points = self._decoder.decode(packets)
        except RuntimeError as err:  # the C++ decoder's complaint about a packet
            raise BagFormatError(f"undecodable Velodyne packets ({err})") from err
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 8)
        head = int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)
        # the decoder's time column is relative to its own scan stamp (the last packet's
        # host time)
        t = (pts[:, 4].astype(np.float64) + scan_stamp.host - head / NS_PER_S).astype(np.float32)
        finite = np.isfinite(pts[:, :3]).all(axis=1)
        zero = finite & ~pts[:, :3].any(axis=1)
        keep = finite & ~zero
        return head, Cloud(
            x=pts[keep, 0],
            y=pts[keep, 1],
            z=pts[keep, 2],
            intensity=pts[keep, 3],
            ring=pts[keep, 6].astype(np.uint16),
            t_offset=t[keep],
            n_nonfinite=int((~finite).sum()),
            n_zero=int(zero.sum()),
        )

    def record(self) -> dict[str, Any]:
        """What the manifest says about the decoding."""
        model = self._decoder.model_id
        return {
            "type": VELODYNE_SCAN,
            "decoder": f"velodyne-decoder {metadata.version('velodyne-decoder')}",
            "model": getattr(model, "name", None if model is None else str(model)),
            "model_from": "--lidar-model" if self.model_asked else "the packets",
            "calibration": self.calibration or "velodyne-decoder's bundled one for the model",
        }


def ouster_topics(topics: dict[str, Any]) -> tuple[list[str], str | None]:
    """The Ouster lidar packet topics (most messages first) and the metadata topic."""
    lidar = sorted(
        (t for t in topics.values() if t.msgtype in OUSTER_PACKETS and "imu" not in t.name),
        key=lambda t: (-t.msgcount, t.name),
    )
    meta = [t.name for t in topics.values() if t.msgtype == STRING and "metadata" in t.name]
    return [t.name for t in lidar], (sorted(meta)[0] if meta else None)


class OusterDecoder:
    """Decode one bag's Ouster lidar packets into whole frames (one decoder per bag).

    Args:
        metadata: the sensor metadata JSON (as the driver records it).
        source: where the metadata came from (for the manifest).
    """

    def __init__(self, metadata: str, source: str) -> None:
        import importlib

        try:
            core: Any = importlib.import_module("ouster.sdk.core")
        except ImportError:
            raise UsageError(
                "decoding Ouster packets needs ouster-sdk: run 'make install' (it installs "
                "ouster-sdk without its pins), or record the driver's PointCloud2 topic"
            ) from None
        try:
            self.info = core.SensorInfo(metadata)
        except Exception as err:  # the metadata parser raises several types
            raise BagFormatError(
                f"{source}: not Ouster sensor metadata ({str(err).splitlines()[0][:100]}); "
                "pass the sensor's metadata JSON with --sensor-metadata FILE"
            ) from None
        self._core = core
        self._format = core.PacketFormat(self.info)
        self._batcher = core.FrameBatcher(self.info)
        self._frame = core.LidarFrame(self.info)
        self._xyz = core.XYZLut(self.info)
        self.source = source
        self.frames = 0
        self.incomplete = 0
        self.frame_id = OUSTER_FRAME

    def decode(self, msg: Any, log_time_ns: int) -> tuple[int, Cloud] | None:
        """Add one packet; returns (stamp ns, points) when it completes a frame, else None."""
        core = self._core
        buf = np.frombuffer(bytes(msg.buf), dtype=np.uint8)
        if buf.size != self._format.lidar_packet_size:
            raise BagFormatError(
                f"an Ouster packet of {buf.size} bytes where the metadata's "
                f"{self.info.format.udp_profile_lidar} format has "
                f"{self._format.lidar_packet_size}"
            )
        pkt = core.LidarPacket(self._format)
        pkt.buf[:] = buf
        pkt.host_timestamp = int(log_time_ns)
        if not self._batcher.batch(pkt, self._frame):
            return None
        frame, self._frame = self._frame, core.LidarFrame(self.info)
        if not frame.complete():
            self.incomplete += 1
        self.frames += 1
        return self._cloud(frame)

    def _cloud(self, frame: Any) -> tuple[int, Cloud]:
        h, w = frame.h, frame.w
        valid_col = (np.asarray(frame.status) & 1).astype(bool)
        first = int(np.flatnonzero(valid_col)[0]) if valid_col.any() else 0
        col_ns = np.asarray(frame.timestamp, dtype=np.int64)
        stamp = int(frame.get_first_valid_packet_timestamp())
        t_col = ((col_ns - col_ns[first]) * 1e-9).astype(np.float32)
        xyz = np.asarray(self._xyz(frame), dtype=np.float64).reshape(h, w, 3)
        rng = np.asarray(frame.field("RANGE")).reshape(h, w)
        field = "REFLECTIVITY" if frame.has_field("REFLECTIVITY") else "SIGNAL"
        inten = np.asarray(frame.field(field), dtype=np.float32).reshape(h, w)
        ret = (rng > 0) & valid_col[None, :]
        finite = np.isfinite(xyz).all(axis=2)
        keep = ret & finite
        ring = np.broadcast_to(np.arange(h, dtype=np.uint16)[:, None], (h, w))
        tt = np.broadcast_to(t_col[None, :], (h, w))
        return stamp, Cloud(
            x=xyz[..., 0][keep].astype(np.float32),
            y=xyz[..., 1][keep].astype(np.float32),
            z=xyz[..., 2][keep].astype(np.float32),
            intensity=inten[keep],
            ring=ring[keep],
            t_offset=tt[keep],
            n_nonfinite=int((ret & ~finite).sum()),
            n_zero=int((~(rng > 0) & valid_col[None, :]).sum()),
        )

    def record(self) -> dict[str, Any]:
        """What the manifest says about the decoding."""
        fmt = self.info.format
        return {
            "type": "ouster packets",
            "decoder": f"ouster-sdk {metadata.version('ouster-sdk')}",
            "model": str(self.info.prod_line),
            "firmware": str(self.info.fw_rev),
            "lidar_mode": str(self.info.config.lidar_mode),
            "columns_per_frame": int(fmt.columns_per_frame),
            "pixels_per_column": int(fmt.pixels_per_column),
            "udp_profile_lidar": str(fmt.udp_profile_lidar),
            "metadata_from": self.source,
            "frames": self.frames,
            "incomplete_frames": self.incomplete,
            "frame_id": self.frame_id,
            "stamp": "bag log time of each frame's first valid packet",
        }
