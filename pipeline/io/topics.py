"""Which topics to extract: the LiDAR and the motion source, chosen once and explained.

LiDAR: a ``sensor_msgs/msg/PointCloud2`` topic. Among several, names that contain
one of :data:`LIDAR_HINTS` win, then the densest (points in its first scan, so a
2-D laser beats a sparse radar target list), then the most messages, then the name
(so the choice is stable). Motion: ``nav_msgs/msg/Odometry`` first (preferring
:data:`ODOM_HINTS`, then message count), else ``/tf`` to derive odom->base_link.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pipeline.errors import MissingDataError

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

    from pipeline.io.readers.base import Topic

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
LIDAR_HINTS = ("velodyne", "points", "lidar")
ODOM_HINTS = ("filtered", "odom")


@dataclass(frozen=True)
class Choice:
    """A chosen topic, why it was chosen, and the other candidates."""

    topic: str | None
    kind: str  # "pointcloud2", "velodyne"/"ouster" (packets), "odometry", "tf" or "none"
    reason: str
    alternatives: list[str] = field(default_factory=list)


def _rank(
    topics: list[Topic], hints: tuple[str, ...], density: Callable[[str], int] | None = None
) -> list[Topic]:
    def key(t: Topic) -> tuple[int, int, int, str]:
        hinted = any(h in t.name.lower() for h in hints)
        dense = density(t.name) if density is not None and len(topics) > 1 else 0
        return (0 if hinted else 1, -dense, -t.msgcount, t.name)

    return sorted(topics, key=key)


def _listing(topics: dict[str, Topic]) -> str:
    if not topics:
        return "the log has no topics"
    return "topics in the log: " + ", ".join(
        f"{t.name} ({t.msgtype or 'no schema'}, {t.msgcount})" for t in topics.values()
    )


def choose_lidar(
    topics: dict[str, Topic],
    override: str | None,
    where: Path,
    density: Callable[[str], int] | None = None,
) -> Choice:
    """Pick the PointCloud2 topic to extract.

    ``density(topic)`` gives the points of one scan of ``topic`` (only asked when
    there are several candidates).

    Raises:
        MissingDataError: No PointCloud2 topic, or ``override`` is absent / not a PointCloud2.
    """
    from pipeline.io.packets import OUSTER_PACKETS, VELODYNE_SCAN, ouster_topics, packet_refusal

    clouds = [t for t in topics.values() if t.msgtype == POINTCLOUD2]
    flags = " or ".join(f"--lidar-topic {t.name}" for t in clouds)
    if override is not None:
        t = topics.get(override)
        if t is not None and t.msgtype == VELODYNE_SCAN:
            return Choice(override, "velodyne", "set by --lidar-topic / params (packets)")
        if t is not None and t.msgtype in OUSTER_PACKETS:
            return Choice(override, "ouster", "set by --lidar-topic / params (packets)")
        refusal = packet_refusal(t.msgtype, override, where) if t is not None else None
        if refusal is not None:
            raise refusal
        if t is None or t.msgtype != POINTCLOUD2:
            what = "is not in the log" if t is None else f"is {t.msgtype}, not PointCloud2"
            hint = f"pass {flags}" if clouds else _listing(topics)
            raise MissingDataError(f"{where}: --lidar-topic {override} {what}; {hint}")
        others = [c.name for c in clouds if c.name != override]
        return Choice(override, "pointcloud2", "set by --lidar-topic / params", others)
    if not clouds:
        scans = sorted(
            (t for t in topics.values() if t.msgtype == VELODYNE_SCAN),
            key=lambda t: (-t.msgcount, t.name),
        )
        if scans:
            return Choice(
                scans[0].name,
                "velodyne",
                "no PointCloud2 topic; Velodyne packets, decoded with velodyne-decoder",
                [f"--lidar-topic {t.name}" for t in scans[1:]],
            )
        ouster, _ = ouster_topics(topics)
        if ouster:
            return Choice(
                ouster[0],
                "ouster",
                "no PointCloud2 topic; Ouster lidar packets, decoded with ouster-sdk",
                [f"--lidar-topic {t}" for t in ouster[1:]],
            )
        lidar_first = sorted(
            topics.values(),
            key=lambda t: (not any(h in t.name.lower() for h in LIDAR_HINTS), t.name),
        )
        for t in lidar_first:
            refusal = packet_refusal(t.msgtype, t.name, where)
            if refusal is not None:
                raise refusal
        raise MissingDataError(
            f"{where}: no sensor_msgs/PointCloud2 topic, so there is no LiDAR to extract; "
            f"{_listing(topics)}. Record the LiDAR as PointCloud2 (e.g. run the driver's "
            "packet-to-cloud node) and extract that log"
        )
    ranked = _rank(clouds, LIDAR_HINTS, density)
    best = ranked[0]
    if len(ranked) == 1:
        reason = "the only PointCloud2 topic"
    elif any(h in best.name.lower() for h in LIDAR_HINTS):
        reason = f"PointCloud2 whose name suggests a LiDAR ({'/'.join(LIDAR_HINTS)}), densest"
    else:
        reason = "the densest PointCloud2 topic (most points per scan), then most messages"
    return Choice(best.name, "pointcloud2", reason, [f"--lidar-topic {t.name}" for t in ranked[1:]])


def choose_motion(topics: dict[str, Topic], override: str | None, where: Path) -> Choice:
    """Pick the motion source: an Odometry topic, else ``/tf``, else none.

    Raises:
        MissingDataError: ``override`` is absent or neither Odometry nor TF.
    """
    odoms = [t for t in topics.values() if t.msgtype == ODOMETRY]
    tfs = [t for t in topics.values() if t.msgtype in TF_TYPES and t.name != TF_STATIC_TOPIC]
    alts = [f"--odom-topic {t.name}" for t in (*odoms, *tfs)]
    if override is not None:
        t = topics.get(override)
        if t is None or (t.msgtype != ODOMETRY and t.msgtype not in TF_TYPES):
            what = "is not in the log" if t is None else f"is {t.msgtype}, not Odometry or TF"
            hint = f"pass {' or '.join(alts)}" if alts else "the log has no Odometry or TF topic"
            raise MissingDataError(f"{where}: --odom-topic {override} {what}; {hint}")
        kind = "odometry" if t.msgtype == ODOMETRY else "tf"
        return Choice(override, kind, "set by --odom-topic / params", _without(alts, override))
    if odoms:
        best = _rank(odoms, ODOM_HINTS)[0]
        reason = "nav_msgs/Odometry (preferred over TF)"
        return Choice(best.name, "odometry", reason, _without(alts, best.name))
    tf = next((t for t in tfs if t.name == TF_TOPIC), tfs[0] if tfs else None)
    if tf is not None:
        reason = "no Odometry topic; odom->base_link derived from TF"
        return Choice(tf.name, "tf", reason, _without(alts, tf.name))
    return Choice(None, "none", "no nav_msgs/Odometry and no /tf topic in the log", [])


def _without(flags: list[str], topic: str) -> list[str]:
    return [f for f in flags if f != f"--odom-topic {topic}"]
