"""Motion and static transforms: nav_msgs/Odometry rows, TF-derived odometry, tf_static.

Frame ids are normalized (no leading ``/``). TF-derived odometry takes the
``parent -> child`` transform (default ``odom -> base_link``), directly or composed
over a chain of TF edges (:class:`TfCollector`), and computes body-frame velocities
``vx, vy`` and yaw rate ``wz`` by central finite differences in time.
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
    """Collects the motion edge and the static transforms from TF messages.

    The motion ``parent -> child`` is a direct ``/tf`` edge when the log has one, else
    the chain of edges between the two frames (any depth, either direction, static
    edges from ``/tf_static`` or constant ``/tf`` ones), composed at the stamps of its
    most frequent moving edge; the other moving edges of the chain are interpolated
    there (linear position, slerp), and stamps outside any of them are dropped.
    """

    def __init__(self, parent: str, child: str) -> None:
        self.parent = frame(parent)
        self.child = frame(child)
        self.static: dict[tuple[str, str], list[float]] = {}
        # every /tf edge's samples: int64 stamps (ns) and 7 values each
        self._samples: dict[tuple[str, str], tuple[list[int], list[list[float]]]] = {}
        self._dynamic: dict[tuple[str, str], list[float] | None] = {}
        self.chain: list[str] = []  # the frames the motion was composed over (for the manifest)

    def add_static(self, msg: Any) -> None:
        for tr in msg.transforms:
            self.static[(frame(tr.header.frame_id), frame(tr.child_frame_id))] = _transform_values(
                tr
            )

    def add_tf(self, msg: Any) -> None:
        for tr in msg.transforms:
            edge = (frame(tr.header.frame_id), frame(tr.child_frame_id))
            values = _transform_values(tr)
            stamps, rows = self._samples.setdefault(edge, ([], []))
            stamps.append(stamp_ns(tr.header))
            rows.append(values)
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
            e: (v, "/tf (constant)")
            for e, v in self._dynamic.items()
            if v is not None and e != (self.parent, self.child)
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
        """Odom columns of the motion edge or chain (empty arrays when there is none)."""
        stamps, poses = self._motion()
        return derive_odometry(stamps, poses)

    def _motion(self) -> tuple[np.ndarray, np.ndarray]:
        direct = self._samples.get((self.parent, self.child))
        if direct is not None:
            self.chain = [self.parent, self.child]
            return np.asarray(direct[0], np.int64), np.asarray(direct[1], np.float64).reshape(-1, 7)
        path = self._path()
        if path is None:
            return np.zeros(0, np.int64), np.zeros((0, 7))
        moving = [e for e, _ in path if e in self._samples and self._dynamic.get(e) is None]
        if not moving:  # a chain of constant edges does not move: no odometry from it
            return np.zeros(0, np.int64), np.zeros((0, 7))
        ref = max(moving, key=lambda e: len(self._samples[e][0]))
        stamps = np.unique(np.asarray(self._samples[ref][0], np.int64))
        keep = np.ones(len(stamps), bool)
        pos = np.zeros((len(stamps), 3))
        quat = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (len(stamps), 1))
        for edge, forward in path:
            if edge in self.static or (edge in self._dynamic and self._dynamic[edge] is not None):
                v = np.asarray(self.static.get(edge) or self._dynamic[edge], np.float64)
                t_e, q_e = np.tile(v[:3], (len(stamps), 1)), np.tile(v[3:], (len(stamps), 1))
            else:
                t_e, q_e, inside = _sample(self._samples[edge], stamps)
                keep &= inside
            if not forward:
                t_e, q_e = _inverse(t_e, q_e)
            pos, quat = _compose(pos, quat, t_e, q_e)
        self.chain = [path[0][0][0] if path[0][1] else path[0][0][1]] + [
            e[1] if fwd else e[0] for e, fwd in path
        ]
        return stamps[keep], np.concatenate([pos, quat], axis=1)[keep]

    def _path(self) -> list[tuple[tuple[str, str], bool]] | None:
        """Edges from parent to child (each with its direction), by breadth-first search."""
        edges = set(self.static) | set(self._samples)
        nbrs: dict[str, list[tuple[str, tuple[str, str], bool]]] = {}
        for a, b in sorted(edges):
            nbrs.setdefault(a, []).append((b, (a, b), True))
            nbrs.setdefault(b, []).append((a, (a, b), False))
        prev: dict[str, tuple[str, tuple[str, str], bool] | None] = {self.parent: None}
        queue = [self.parent]
        while queue:
            cur = queue.pop(0)
            if cur == self.child:
                break
            for nxt, edge, fwd in nbrs.get(cur, []):
                if nxt not in prev:
                    prev[nxt] = (cur, edge, fwd)
                    queue.append(nxt)
        if self.child not in prev:
            return None
        out: list[tuple[tuple[str, str], bool]] = []
        node = self.child
        while (step := prev[node]) is not None:
            out.append((step[1], step[2]))
            node = step[0]
        return out[::-1]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    qv = np.concatenate([v, np.zeros((len(v), 1))], axis=1)
    conj = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return _qmul(_qmul(q, qv), conj)[:, :3]


def _compose(
    t_a: np.ndarray, q_a: np.ndarray, t_b: np.ndarray, q_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``T_a * T_b`` for (N, 3) translations and (N, 4) xyzw quaternions."""
    q = _qmul(q_a, q_b)
    return t_a + _rotate(q_a, t_b), q / np.linalg.norm(q, axis=1, keepdims=True)


def _inverse(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    conj = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return -_rotate(conj, t), conj


def _sample(
    samples: tuple[list[int], list[list[float]]], query: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One moving edge at ``query`` stamps: positions, quaternions, and which lie inside."""
    st = np.asarray(samples[0], np.int64)
    rows = np.asarray(samples[1], np.float64).reshape(-1, 7)
    order = np.argsort(st, kind="stable")
    st, rows = st[order], rows[order]
    inside = (query >= st[0]) & (query <= st[-1])
    hi = np.clip(np.searchsorted(st, query, side="left"), 1, max(len(st) - 1, 1))
    lo = hi - 1 if len(st) > 1 else hi
    span = (st[hi] - st[lo]).astype(np.float64)
    u = np.where(span > 0, (query - st[lo]).astype(np.float64) / np.where(span > 0, span, 1), 0.0)
    u = np.clip(u, 0.0, 1.0)[:, None]
    t = rows[lo, :3] + (rows[hi, :3] - rows[lo, :3]) * u
    qa, qb = rows[lo, 3:], rows[hi, 3:]
    dot = np.sum(qa * qb, axis=1, keepdims=True)
    qb = np.where(dot < 0, -qb, qb)  # the short way
    q = qa + (qb - qa) * u  # nlerp: TF samples are close in time, so it is slerp to 1e-6
    return t, q / np.linalg.norm(q, axis=1, keepdims=True), inside


def _yaw(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray, qw: np.ndarray) -> np.ndarray:
    yaw: np.ndarray = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return yaw


def derive_odometry(stamps: np.ndarray, poses: np.ndarray) -> dict[str, np.ndarray]:
    """Odom columns from (N,) int64 ``stamps`` (ns) and ``(N, 7)`` rows ``x, y, z, qx, qy,
    qz, qw``.

    Duplicate stamps keep the first sample. Velocities are central differences
    (one-sided at the ends) of position and unwrapped yaw, rotated into the body frame.
    The stamps stay integers (as float64 they would be quantized to 256 ns).
    """
    stamps = np.asarray(stamps, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    order = np.argsort(stamps, kind="stable")
    stamps = stamps[order]
    poses = poses[order]
    keep = np.ones(stamps.shape[0], dtype=bool)
    keep[1:] = np.diff(stamps) > 0
    stamps, poses = stamps[keep], poses[keep]
    out = {name: poses[:, i].copy() for i, name in enumerate(ODOM_COLUMNS[1:8])}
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
