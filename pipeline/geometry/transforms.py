"""Rigid-body transforms: quaternions, SE(3)/SE(2), pose interpolation, static TF lookup.

Conventions: quaternions are ``(qx, qy, qz, qw)`` (ROS order), homogeneous
transforms are ``(..., 4, 4)`` float64 arrays, and ``T_a_b`` maps points from
frame ``b`` into frame ``a``. Every function is vectorized over leading axes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import MissingDataError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from pipeline.io.extracted import StaticTransform

# Below this |sin(theta)| slerp falls back to normalized lerp (the arc is a line there).
_SLERP_LINEAR_EPS = 1e-6


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4); a zero quaternion becomes the identity."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    ident = np.zeros_like(q)
    ident[..., 3] = 1.0
    safe = np.where(n > 0, n, 1.0)
    return np.where(n > 0, q / safe, ident)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of (..., 4) quaternions (rotation b first, then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse rotation of unit quaternions (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions -> (..., 3, 3) rotation matrices."""
    x, y, z, w = np.moveaxis(quat_normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with qw >= 0.

    Uses the largest-diagonal branch per matrix so it stays accurate near 180°.
    """
    r = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack(
        [
            np.stack(
                [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                 r[..., 1, 0] - r[..., 0, 1], 1 + trace], -1),
            np.stack(
                [1 + m00 - m11 - m22, r[..., 0, 1] + r[..., 1, 0],
                 r[..., 0, 2] + r[..., 2, 0], r[..., 2, 1] - r[..., 1, 2]], -1),
            np.stack(
                [r[..., 0, 1] + r[..., 1, 0], 1 - m00 + m11 - m22,
                 r[..., 1, 2] + r[..., 2, 1], r[..., 0, 2] - r[..., 2, 0]], -1),
            np.stack(
                [r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1],
                 1 - m00 - m11 + m22, r[..., 1, 0] - r[..., 0, 1]], -1),
        ],
        axis=-2,
    )  # fmt: skip
    choice = np.argmax(np.stack([trace, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cands, choice[..., None, None], axis=-2)[..., 0, :]
    q = quat_normalize(q)
    return np.where(q[..., 3:] < 0, -q, q)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation from ``q0`` (t=0) to ``q1`` (t=1) along the short arc."""
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # q and -q are the same rotation: take the short way
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    linear = sin_t < _SLERP_LINEAR_EPS
    safe = np.where(linear, 1.0, sin_t)
    w0 = np.where(linear, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(linear, t, np.sin(t * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def yaw_of(q: np.ndarray) -> np.ndarray:
    """Heading (rotation about z) of (..., 4) quaternions, radians in (-pi, pi]."""
    x, y, z, w = np.moveaxis(quat_normalize(q), -1, 0)
    return np.asarray(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """(...,) yaw -> (..., 4) quaternions about z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(yaw)
    return np.stack([zero, zero, np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def se3(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(..., 3) positions + (..., 4) quaternions -> (..., 4, 4) transforms."""
    position = np.asarray(position, dtype=np.float64)
    rot = quat_to_matrix(quat)
    shape = np.broadcast_shapes(position.shape[:-1], rot.shape[:-2])
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = position
    out[..., 3, 3] = 1.0
    return out


def se3_parts(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 4, 4) transforms -> ((..., 3) positions, (..., 4) quaternions)."""
    t = np.asarray(t, dtype=np.float64)
    return t[..., :3, 3].copy(), matrix_to_quat(t[..., :3, :3])


def se3_inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms (no general matrix inverse)."""
    t = np.asarray(t, dtype=np.float64)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def se3_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b`` for (..., 4, 4) transforms (apply b first)."""
    return np.asarray(np.matmul(a, b))


def transform_points(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply one (4, 4) transform to (N, 3) points; keeps float32 input as float32."""
    pts = np.asarray(pts)
    rot = t[:3, :3].astype(pts.dtype if pts.dtype == np.float32 else np.float64)
    trans = t[:3, 3].astype(rot.dtype)
    return np.asarray(pts @ rot.T + trans)


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Angle (radians) of (..., 3, 3) rotation matrices."""
    tr = np.trace(np.asarray(r), axis1=-2, axis2=-1)
    return np.asarray(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return np.asarray((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def se2_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b`` for (..., 3) planar poses ``(x, y, yaw)``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            wrap_angle(a[..., 2] + b[..., 2]),
        ],
        axis=-1,
    )


def se2_inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of (..., 3) planar poses."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            -c * a[..., 0] - s * a[..., 1],
            s * a[..., 0] - c * a[..., 1],
            wrap_angle(-a[..., 2]),
        ],
        axis=-1,
    )


@dataclass(frozen=True)
class InterpolatedPoses:
    """Poses looked up at query stamps.

    Attributes:
        position: (N, 3) interpolated positions (NaN where not ``inside``).
        quat: (N, 4) interpolated orientations (NaN where not ``inside``).
        inside: (N,) query lies within the sample time range.
        gap_s: (N,) spacing of the two samples around the query (inf outside).
    """

    position: np.ndarray
    quat: np.ndarray
    inside: np.ndarray
    gap_s: np.ndarray


def interpolate_poses(
    stamps_ns: np.ndarray, position: np.ndarray, quat: np.ndarray, query_ns: np.ndarray
) -> InterpolatedPoses:
    """Interpolate a pose track at ``query_ns`` (linear position, slerp orientation).

    Args:
        stamps_ns: (M,) sorted int64 sample stamps.
        position: (M, 3) sample positions.
        quat: (M, 4) sample orientations.
        query_ns: (N,) int64 stamps to look up.

    Returns:
        The poses; queries outside ``[stamps_ns[0], stamps_ns[-1]]`` are NaN.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    query = np.asarray(query_ns, dtype=np.int64)
    n = query.shape[0]
    if stamps.shape[0] == 0:
        nan3 = np.full((n, 3), np.nan)
        return InterpolatedPoses(
            nan3, np.full((n, 4), np.nan), np.zeros(n, bool), np.full(n, np.inf)
        )
    inside = (query >= stamps[0]) & (query <= stamps[-1])
    hi = np.clip(np.searchsorted(stamps, query, side="left"), 1, max(stamps.shape[0] - 1, 1))
    lo = hi - 1
    if stamps.shape[0] == 1:
        lo = hi = np.zeros(n, dtype=np.int64)
    span = (stamps[hi] - stamps[lo]).astype(np.float64)
    # exact hits on a sample need no neighbour; integer ns differences keep precision
    t = np.where(
        span > 0, (query - stamps[lo]).astype(np.float64) / np.where(span > 0, span, 1), 0.0
    )
    t = np.clip(t, 0.0, 1.0)
    pos = position[lo] + (position[hi] - position[lo]) * t[:, None]
    q = slerp(quat[lo], quat[hi], t)
    gap = span * 1e-9
    # a query on a sample stamp: the first stamp >= it is equal (no np.isin, which would
    # hash the whole track for every lookup)
    first = np.minimum(np.searchsorted(stamps, query, side="left"), stamps.shape[0] - 1)
    exact = stamps[first] == query
    gap = np.where(exact, 0.0, gap)
    pos[~inside] = np.nan
    q[~inside] = np.nan
    return InterpolatedPoses(pos, q, inside, np.where(inside, gap, np.inf))


def static_transform(
    transforms: Sequence[StaticTransform], target: str, source: str, where: str
) -> np.ndarray:
    """``T_target_source`` from a set of static transforms, chaining and inverting edges.

    Args:
        transforms: the static transforms (parent -> child edges).
        target: the frame to map into (e.g. ``base_link``).
        source: the frame points are given in (e.g. the LiDAR frame).
        where: names the input in error messages.

    Raises:
        MissingDataError: no chain of static transforms links the two frames.
    """
    target = target.lstrip("/")
    source = source.lstrip("/")
    if target == source:
        return np.eye(4)
    # graph over frames; edge (a -> b) carries T_a_b
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for tf in transforms:
        t_pc = se3(np.asarray(tf.translation), np.asarray(tf.rotation))
        edges.setdefault(tf.parent, []).append((tf.child, t_pc))
        edges.setdefault(tf.child, []).append((tf.parent, se3_inverse(t_pc)))
    found: dict[str, np.ndarray] = {target: np.eye(4)}
    todo = deque([target])
    while todo:
        frame = todo.popleft()
        for nxt, t_fn in edges.get(frame, []):
            if nxt not in found:
                found[nxt] = found[frame] @ t_fn
                todo.append(nxt)
    if source not in found:
        known = ", ".join(sorted(edges)) or "none"
        raise MissingDataError(
            f"{where}: no static transform links '{source}' to '{target}' "
            f"(frames in tf_static: {known}); re-extract a log that records /tf_static "
            "for the LiDAR mount"
        )
    return found[source]
