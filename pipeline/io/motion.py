"""Motion and static transforms: nav_msgs/Odometry rows, TF-derived odometry, tf_static.

Frame ids are normalized (no leading ``/``). TF-derived odometry takes the
``parent -> child`` transform (default ``odom -> base_link``) and computes body-frame
velocities ``vx, vy`` and yaw rate ``wz`` by central finite differences in time.
Static transforms are those on ``/tf_static`` plus any ``/tf`` edge whose value never
changes over the log (older drivers publish extrinsics on ``/tf``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000
ODOM_COLUMNS = ("stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "wz")
# Two /tf samples of one edge differing by less than this are the same (static) value.
STATIC_TOLERANCE = 1e-9


def frame(name: str) -> str:
    """A frame id without its (ROS1-style) leading slash."""
    return str(name).lstrip("/")


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)


def odometry_row(msg: Any) -> tuple[list[float | int], str, str]:
    """One odom table row (values in :data:`ODOM_COLUMNS` order) and its frame ids."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    lin = msg.twist.twist.linear
    ang = msg.twist.twist.angular
    values: list[float | int] = [
        stamp_ns(msg.header),
        p.x, p.y, p.z, q.x, q.y, q.z, q.w,
        lin.x, lin.y, ang.z,
    ]  # fmt: skip
    return values, frame(msg.header.frame_id), frame(msg.child_frame_id)


def _transform_values(tr: Any) -> list[float]:
    t, r = tr.transform.translation, tr.transform.rotation
    return [float(t.x), float(t.y), float(t.z), float(r.x), float(r.y), float(r.z), float(r.w)]


class TfCollector:
    """Collects the motion edge and the static transforms from TF messages."""

    def __init__(self, parent: str, child: str) -> None:
        self.parent = frame(parent)
        self.child = frame(child)
        self.poses: list[list[float]] = []  # stamp_ns + 7 values per sample
        self.static: dict[tuple[str, str], list[float]] = {}
        self._dynamic: dict[tuple[str, str], list[float] | None] = {}

    def add_static(self, msg: Any) -> None:
        for tr in msg.transforms:
            self.static[(frame(tr.header.frame_id), frame(tr.child_frame_id))] = _transform_values(
                tr
            )

    def add_tf(self, msg: Any) -> None:
        for tr in msg.transforms:
            edge = (frame(tr.header.frame_id), frame(tr.child_frame_id))
            values = _transform_values(tr)
            if edge == (self.parent, self.child):
                self.poses.append([float(stamp_ns(tr.header)), *values])
                continue
            if edge not in self._dynamic:
                self._dynamic[edge] = values
            else:
                seen = self._dynamic[edge]
                if (
                    seen is not None
                    and max(abs(a - b) for a, b in zip(seen, values, strict=True))
                    > STATIC_TOLERANCE
                ):
                    self._dynamic[edge] = None  # it moves: not an extrinsic

    def static_transforms(self) -> list[dict[str, Any]]:
        """The tf_static.json list (see :mod:`pipeline.io.extracted`), sorted by edge."""
        out: dict[tuple[str, str], tuple[list[float], str]] = {
            e: (v, "/tf (constant)") for e, v in self._dynamic.items() if v is not None
        }
        out.update({e: (v, "/tf_static") for e, v in self.static.items()})
        return [
            {
                "parent": p,
                "child": c,
                "translation": v[:3],
                "rotation": v[3:],
                "source": src,
            }
            for (p, c), (v, src) in sorted(out.items())
        ]

    def derived_odometry(self) -> dict[str, np.ndarray]:
        """Odom columns from the motion edge (empty arrays when it never appeared)."""
        poses: np.ndarray = np.asarray(self.poses, dtype=np.float64).reshape(-1, 8)
        return derive_odometry(poses)


def _yaw(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray, qw: np.ndarray) -> np.ndarray:
    yaw: np.ndarray = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return yaw


def derive_odometry(poses: np.ndarray) -> dict[str, np.ndarray]:
    """Odom columns from ``(N, 8)`` rows ``stamp_ns, x, y, z, qx, qy, qz, qw``.

    Duplicate stamps keep the first sample. Velocities are central differences
    (one-sided at the ends) of position and unwrapped yaw, rotated into the body frame.
    """
    stamps = poses[:, 0].astype(np.int64)
    order = np.argsort(stamps, kind="stable")
    stamps = stamps[order]
    poses = poses[order]
    keep = np.ones(stamps.shape[0], dtype=bool)
    keep[1:] = np.diff(stamps) > 0
    stamps, poses = stamps[keep], poses[keep]
    out = {name: poses[:, i + 1].copy() for i, name in enumerate(ODOM_COLUMNS[1:8])}
    out["stamp_ns"] = stamps
    n = stamps.shape[0]
    if n < 2:
        for name in ("vx", "vy", "wz"):
            out[name] = np.zeros(n)
        return out
    t = (stamps - stamps[0]).astype(np.float64) / NS_PER_S
    yaw = np.unwrap(_yaw(out["qx"], out["qy"], out["qz"], out["qw"]))
    dx = np.gradient(out["x"], t)
    dy = np.gradient(out["y"], t)
    c, s = np.cos(yaw), np.sin(yaw)
    out["vx"] = c * dx + s * dy
    out["vy"] = -s * dx + c * dy
    out["wz"] = np.gradient(yaw, t)
    return out
