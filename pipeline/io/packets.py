"""LiDAR packet messages: Velodyne scans decoded with ``velodyne-decoder``; others named.

Velodyne drivers record ``velodyne_msgs/VelodyneScan`` (one revolution of raw 1206-byte
UDP packets per message) rather than PointCloud2. :class:`VelodyneDecoder` turns one
such message into the same :class:`~pipeline.io.pointcloud2.Cloud` a PointCloud2 gives
(x, y, z, intensity, ring, per-point time since the scan stamp), so ``scans.parquet`` does
not tell the two apart; the manifest records what was decoded and how.

The sensor model comes from the packets (the factory bytes) unless ``--lidar-model``
names it; the calibration is velodyne-decoder's bundled one for that model unless
``--calibration FILE`` (a ROS ``velodyne_pointcloud`` calibration YAML) is given.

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

#: packet types we do not decode: maker, and what to use instead
OTHER_PACKETS = {
    "ouster_ros/msg/PacketMsg": (
        "Ouster",
        "ouster-sdk (or record the ouster-ros driver's PointCloud2 topic)",
    ),
    "ouster_sensor_msgs/msg/PacketMsg": (
        "Ouster",
        "ouster-sdk (or record the ouster-ros driver's PointCloud2 topic)",
    ),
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
