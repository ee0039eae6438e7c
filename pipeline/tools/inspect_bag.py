"""``drift-data inspect BAG``: what a log holds, and what each stage would make of it.

One pass over the log's message index (no payload decoded except the first message of
the LiDAR topic, the TF messages and the first metadata string) gives:

- every topic with its type, message count, encoding and rate (count over the span of
  its log times);
- the TF tree (parent → child edges from ``/tf_static`` and the first ``/tf`` messages);
- the LiDAR topic's point fields and layout (PointCloud2), or the packet type found;
- which LiDAR topic and motion source ``extract`` would pick, and why (the same choice
  functions extract uses);
- for each later stage, what is missing and the flag or params line that fixes it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pipeline.errors import PipelineError
from pipeline.io.packets import OTHER_PACKETS, OUSTER_PACKETS, VELODYNE_SCAN, ouster_topics
from pipeline.io.readers import open_bag
from pipeline.io.topics import (
    POINTCLOUD2,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPES,
    choose_lidar,
    choose_motion,
)

if TYPE_CHECKING:
    from pathlib import Path

    from pipeline.io.readers.base import BagReader

NS = 1_000_000_000
TF_SAMPLE = 200  # /tf messages read for the tree (the edges repeat)
POINT_TYPES = {1: "int8", 2: "uint8", 3: "int16", 4: "uint16", 5: "int32", 6: "uint32",
               7: "float32", 8: "float64"}  # fmt: skip


@dataclass
class Inspection:
    """What :func:`inspect_bag` found (JSON-able through :meth:`as_dict`)."""

    path: str
    format: str
    topics: list[dict[str, Any]] = field(default_factory=list)
    tf_edges: list[dict[str, Any]] = field(default_factory=list)
    lidar: dict[str, Any] = field(default_factory=dict)
    motion: dict[str, Any] = field(default_factory=dict)
    packets: list[dict[str, str]] = field(default_factory=list)
    missing: list[dict[str, str]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _spans(reader: BagReader) -> dict[str, tuple[int, int]]:
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    for msg in reader.messages():
        first.setdefault(msg.topic, msg.log_time_ns)
        last[msg.topic] = msg.log_time_ns
    return {t: (first[t], last[t]) for t in first}


def _tf_edges(reader: BagReader) -> list[dict[str, Any]]:
    edges: dict[tuple[str, str], str] = {}
    for topic in (TF_STATIC_TOPIC, TF_TOPIC):
        t = reader.topics.get(topic)
        if t is None or t.msgtype not in TF_TYPES:
            continue
        with contextlib.closing(reader.messages([topic])) as stream:
            for i, msg in enumerate(stream):
                if topic == TF_TOPIC and i >= TF_SAMPLE:
                    break
                with contextlib.suppress(Exception):
                    for tr in reader.deserialize(msg).transforms:
                        key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                        edges.setdefault(key, topic)
    return [{"parent": p, "child": c, "from": src} for (p, c), src in sorted(edges.items())]


def _point_layout(reader: BagReader, topic: str) -> dict[str, Any]:
    with contextlib.closing(reader.messages([topic])) as stream:
        for msg in stream:
            try:
                obj = reader.deserialize(msg)
            except Exception as err:  # the first message does not decode: say so
                return {"error": f"the first message does not decode ({err})"}
            return {
                "frame_id": obj.header.frame_id,
                "width": int(obj.width),
                "height": int(obj.height),
                "point_step": int(obj.point_step),
                "row_step": int(obj.row_step),
                "is_dense": bool(obj.is_dense),
                "fields": [
                    {
                        "name": f.name,
                        "offset": int(f.offset),
                        "type": POINT_TYPES.get(int(f.datatype), str(f.datatype)),
                        "count": int(f.count),
                    }
                    for f in obj.fields
                ],
            }
    return {}


def inspect_bag(bag: Path, msg_dir: Path | None = None) -> Inspection:
    """Inspect ``bag`` (a ROS1 .bag, a ROS2 bag folder or a standalone .mcap)."""
    with open_bag(bag, msg_dir=msg_dir) as reader:
        spans = _spans(reader)
        out = Inspection(path=str(bag), format=reader.format.value)
        for t in sorted(reader.topics.values(), key=lambda t: t.name):
            a, b = spans.get(t.name, (0, 0))
            rate = (t.msgcount - 1) / ((b - a) / NS) if t.msgcount > 1 and b > a else None
            out.topics.append(
                {"topic": t.name, "type": t.msgtype, "count": t.msgcount,
                 "encoding": t.encoding, "rate_hz": round(rate, 2) if rate else None}
            )  # fmt: skip
            if t.msgtype in (VELODYNE_SCAN, *OUSTER_PACKETS, *OTHER_PACKETS):
                maker = "Velodyne" if t.msgtype == VELODYNE_SCAN else (
                    "Ouster" if t.msgtype in OUSTER_PACKETS else OTHER_PACKETS[t.msgtype][0]
                )  # fmt: skip
                decoded = t.msgtype == VELODYNE_SCAN or (
                    t.msgtype in OUSTER_PACKETS and "imu" not in t.name
                )
                out.packets.append(
                    {"topic": t.name, "type": t.msgtype, "maker": maker,
                     "decoded_by_extract": "yes" if decoded else "no"}
                )  # fmt: skip
        out.tf_edges = _tf_edges(reader)
        try:
            lidar = choose_lidar(reader.topics, None, bag)
            out.lidar = {"topic": lidar.topic, "kind": lidar.kind, "why": lidar.reason,
                         "alternatives": lidar.alternatives}  # fmt: skip
            if lidar.kind == "pointcloud2" and lidar.topic is not None:
                out.lidar["layout"] = _point_layout(reader, lidar.topic)
            if lidar.kind == "ouster" and ouster_topics(reader.topics)[1] is None:
                fix = "sensor_metadata: FILE in the robot profile (extract --sensor-metadata)"
                out.missing.append({"stage": "extract", "what": "no Ouster metadata", "fix": fix})
        except PipelineError as err:
            out.lidar = {"topic": None, "error": str(err)}
            fix = "record PointCloud2, or lidar_topic: TOPIC in the robot profile (--lidar-topic)"
            out.missing.append({"stage": "extract", "what": "no LiDAR it can read", "fix": fix})
        try:
            motion = choose_motion(reader.topics, None, bag)
            out.motion = {"topic": motion.topic, "kind": motion.kind, "why": motion.reason}
            if motion.kind == "none":
                out.missing.append({
                    "stage": "register, map, label",
                    "what": "no odometry and no /tf",
                    "fix": "odometry: lidar in the robot profile (register --odometry lidar: "
                    "KISS-ICP), or odom_topic: TOPIC",
                })  # fmt: skip
        except PipelineError as err:
            out.motion = {"topic": None, "error": str(err)}
        frames = {e["child"] for e in out.tf_edges} | {e["parent"] for e in out.tf_edges}
        lidar_frame = str(out.lidar.get("layout", {}).get("frame_id", "")).lstrip("/")
        if out.lidar.get("kind") == "pointcloud2" and lidar_frame and lidar_frame not in frames:
            out.missing.append({
                "stage": "register",
                "what": f"no static TF to the LiDAR frame '{lidar_frame}'",
                "fix": f"base_frame: {lidar_frame} in the robot profile (or publish base_link -> "
                f"{lidar_frame} in /tf_static)",
            })  # fmt: skip
        elif "base_link" not in frames and out.motion.get("kind") != "none":
            out.missing.append({
                "stage": "register",
                "what": "no base_link frame in the TF tree",
                "fix": "base_frame: the robot frame of your odometry, in the robot profile",
            })  # fmt: skip
    return out


def render(ins: Inspection) -> str:
    """The inspection as plain text."""
    lines = [f"{ins.path} ({ins.format})", "", "topics:"]
    for t in ins.topics:
        rate = f"{t['rate_hz']:g} Hz" if t["rate_hz"] else "-"
        lines.append(
            f"  {t['topic']:<40} {t['type']:<36} {t['count']:>7}  {rate:>9}  {t['encoding']}"
        )
    lines += ["", "tf tree:"] + (
        [f"  {e['parent']} -> {e['child']} ({e['from']})" for e in ins.tf_edges] or ["  (none)"]
    )
    lines += ["", f"lidar: {ins.lidar.get('topic')} [{ins.lidar.get('kind', '-')}]"]
    lines.append(f"  why: {ins.lidar.get('why', ins.lidar.get('error', ''))}")
    layout = ins.lidar.get("layout") or {}
    if layout.get("fields"):
        lines.append(
            f"  {layout['width']} x {layout['height']} points, point_step {layout['point_step']}, "
            f"frame {layout['frame_id']}"
        )
        lines += [
            f"    {f['name']}: {f['type']} x{f['count']} @ {f['offset']}" for f in layout["fields"]
        ]
    for p in ins.packets:
        lines.append(
            f"  packets: {p['topic']} {p['type']} ({p['maker']}; "
            f"decoded by extract: {p['decoded_by_extract']})"
        )
    lines += ["", f"motion: {ins.motion.get('topic')} [{ins.motion.get('kind', '-')}]"]
    lines.append(f"  why: {ins.motion.get('why', ins.motion.get('error', ''))}")
    lines += ["", "missing:"] + (
        [f"  {m['stage']}: {m['what']}; fix: {m['fix']}" for m in ins.missing] or ["  nothing"]
    )
    return "\n".join(lines)


__all__ = ["POINTCLOUD2", "Inspection", "inspect_bag", "render"]
