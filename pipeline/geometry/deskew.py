"""Motion compensation (de-skew) of a spinning LiDAR sweep, one pose per point.

A point measured ``t_offset`` seconds after the scan stamp was seen from the pose the
sensor had at that instant. :class:`Deskewer` moves every point into the sensor frame
at the stamp with the pose interpolated at the point's own time (linear in position,
slerp in orientation, exactly as :func:`~pipeline.geometry.transforms.interpolate_poses`)
from a pose track: odometry, which is smooth over one sweep even where it drifts, or a
registered trajectory. Only the motion *within* the sweep, relative to the stamp, is
used, so the result does not depend on the track's drift or frame: registration,
mapping and the sample clouds apply it before their own stamp pose, and all three see
the same points.

Cost: between two samples of the track the interpolated rotation turns about one fixed
axis, so per track segment the points get one Rodrigues rotation (a cosine and a sine
per point) and one 3x3 product; points are grouped by segment with one integer sort
(none for time-ordered sweeps, as drivers emit them). No per-point matrices, no
Python loop per point: about as fast as the 10-bin approximation it replaces.

A scan falls back to its raw points, and is counted as such in :class:`DeskewCounts`,
when it has no per-point time (no ``t_offset``, wrong length, or all times zero) or
when the track does not cover the whole sweep.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from pipeline.geometry.transforms import (
    interpolate_poses,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)

DESKEWED = "deskewed"
RAW_NO_TIME = "raw_no_time"
RAW_NO_POSE = "raw_no_pose"

# rotation angles below this are the identity (the Rodrigues axis is undefined there)
_MIN_ANGLE = 1e-12


@dataclass
class DeskewCounts:
    """Scans per de-skew outcome (empty scans are not counted).

    Attributes:
        deskewed: moved point by point to the stamp.
        raw_no_time: kept raw: no per-point time (no ``t_offset``, or all zero).
        raw_no_pose: kept raw: the pose track does not cover the sweep.
    """

    deskewed: int = 0
    raw_no_time: int = 0
    raw_no_pose: int = 0

    def add(self, outcome: str) -> None:
        setattr(self, outcome, getattr(self, outcome) + 1)

    @property
    def raw(self) -> int:
        """Scans that fell back to their raw points."""
        return self.raw_no_time + self.raw_no_pose

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


class Deskewer:
    """Moves every point of a sweep into the sensor frame at the scan stamp.

    Args:
        stamps_ns: (M,) sorted int64 stamps of the pose track (base_link in a fixed frame).
        position: (M, 3) positions.
        quat: (M, 4) orientations ``(qx, qy, qz, qw)``.
        counts: where the outcome of every :meth:`apply` is tallied (a new one if None).
    """

    def __init__(
        self,
        stamps_ns: np.ndarray,
        position: np.ndarray,
        quat: np.ndarray,
        counts: DeskewCounts | None = None,
    ) -> None:
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        self._stamps = stamps[order]
        self._pos = np.asarray(position, dtype=np.float64)[order]
        self._quat = quat_normalize(np.asarray(quat, dtype=np.float64)[order])
        self.counts = counts if counts is not None else DeskewCounts()

    @classmethod
    def from_odom(cls, odom: dict[str, np.ndarray], counts: DeskewCounts | None = None) -> Deskewer:
        """A de-skewer on the odometry columns of an extract folder (``ExtractFolder.odom``)."""
        return cls(
            odom["stamp_ns"],
            np.stack([odom["x"], odom["y"], odom["z"]], axis=1),
            np.stack([odom["qx"], odom["qy"], odom["qz"], odom["qw"]], axis=1),
            counts,
        )

    def apply(
        self,
        xyz: np.ndarray,
        t_offset: np.ndarray | None,
        stamp_ns: int,
        t_base_lidar: np.ndarray,
        target: np.ndarray | None = None,
    ) -> np.ndarray:
        """De-skewed (N, 3) float32 points, the outcome tallied in :attr:`counts`.

        See :meth:`deskew`; without ``target`` a fallback returns ``xyz`` itself.
        """
        out, outcome = self.deskew(xyz, t_offset, stamp_ns, t_base_lidar, target)
        if outcome:
            self.counts.add(outcome)
        return out

    def deskew(
        self,
        xyz: np.ndarray,
        t_offset: np.ndarray | None,
        stamp_ns: int,
        t_base_lidar: np.ndarray,
        target: np.ndarray | None = None,
    ) -> tuple[np.ndarray, str]:
        """De-skew one sweep without counting it.

        Args:
            xyz: (N, 3) points in the LiDAR frame, each at its own firing time.
            t_offset: (N,) seconds of each point after ``stamp_ns`` (None: unknown).
            stamp_ns: the scan stamp, the time the output frame refers to.
            t_base_lidar: (4, 4) LiDAR extrinsic ``T_base_lidar``.
            target: optional (4, 4) transform applied after (e.g. the scan's registered
                ``T_odom_lidar``), folded into the same pass.

        Returns:
            The (N, 3) float32 points (in the LiDAR frame at ``stamp_ns``, then moved by
            ``target``) and the outcome (:data:`DESKEWED`, :data:`RAW_NO_TIME`,
            :data:`RAW_NO_POSE`, or "" for an empty scan). A fallback moves the raw
            points by ``target`` only (without one, it returns ``xyz`` unchanged).
        """
        n = xyz.shape[0]
        if n == 0:
            return _raw(xyz, target), ""
        if t_offset is None or t_offset.shape[0] != n:
            return _raw(xyz, target), RAW_NO_TIME
        t = np.asarray(t_offset, dtype=np.float32)
        if not np.isfinite(t).all():
            t = np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)
        lo, hi = min(float(t.min()), 0.0), max(float(t.max()), 0.0)
        if lo == hi:
            return _raw(xyz, target), RAW_NO_TIME
        # knots: the sweep's two ends and every track sample strictly between them
        lo_ns = stamp_ns + int(np.floor(lo * 1e9))
        hi_ns = stamp_ns + int(np.ceil(hi * 1e9))
        a, b = np.searchsorted(self._stamps, [lo_ns, hi_ns], side="right")
        inner = self._stamps[a:b]
        inner = np.unique(inner[(inner > lo_ns) & (inner < hi_ns)])
        knots_ns = np.concatenate([[lo_ns], inner, [hi_ns]])
        looked = interpolate_poses(
            self._stamps, self._pos, self._quat, np.concatenate([[stamp_ns], knots_ns])
        )
        if not looked.inside.all():
            return _raw(xyz, target), RAW_NO_POSE
        moved = _move(
            xyz, t, stamp_ns, knots_ns, looked.position, looked.quat, t_base_lidar, target
        )
        return moved, DESKEWED


def _raw(xyz: np.ndarray, target: np.ndarray | None) -> np.ndarray:
    if target is None:
        return xyz
    return np.asarray(
        np.asarray(xyz, dtype=np.float32) @ target[:3, :3].T.astype(np.float32)
        + target[:3, 3].astype(np.float32),
        dtype=np.float32,
    )


def _move(
    xyz: np.ndarray,
    t: np.ndarray,
    stamp_ns: int,
    knots_ns: np.ndarray,
    position: np.ndarray,
    quat: np.ndarray,
    t_base_lidar: np.ndarray,
    target: np.ndarray | None,
) -> np.ndarray:
    """Apply the per-point interpolated motion (see :meth:`Deskewer.deskew`).

    ``position``/``quat`` hold the pose at the stamp first, then at every knot.
    With E = ``t_base_lidar``, T_s the stamp pose and T(t) the pose at a point's time,
    the point maps to ``target E^-1 T_s^-1 T(t) E x``. On the segment from knot k to
    k+1, T(t) = (R_k Exp(u phi_k), p_k + u dp_k) with phi_k the body-frame rotation
    vector from knot k to k+1 and u in [0, 1]: that is slerp and linear position.
    The per-point arithmetic is float32 (every term is metres from the sensor, or a
    fixed offset added once); the per-segment transforms are float64.
    """
    r_e = t_base_lidar[:3, :3]
    p_e = t_base_lidar[:3, 3]
    r_s = quat_to_matrix(quat[0])
    # W = target E^-1 T_s^-1, as rotation and translation
    w_rot = r_e.T @ r_s.T
    w_t = -(w_rot @ position[0]) - r_e.T @ p_e
    if target is not None:
        w_rot, w_t = target[:3, :3] @ w_rot, target[:3, :3] @ w_t + target[:3, 3]
    q_k, p_k = quat[1:], position[1:]
    r_k = quat_to_matrix(q_k[:-1])  # (K, 3, 3) segment start orientations
    dq = quat_multiply(quat_conjugate(q_k[:-1]), q_k[1:])
    dq = np.where(dq[:, 3:] < 0, -dq, dq)  # the short way, as slerp takes it
    sin_half = np.linalg.norm(dq[:, :3], axis=1)
    angle = 2.0 * np.arctan2(sin_half, dq[:, 3])  # (K,) rotation angle per segment
    axis = dq[:, :3] / np.where(sin_half > 0, sin_half, 1.0)[:, None]
    m_k = (w_rot @ r_k).astype(np.float32)  # (K, 3, 3)
    b_k = p_k[:-1] @ w_rot.T + w_t  # (K, 3)
    d_k = ((p_k[1:] - p_k[:-1]) @ w_rot.T).astype(np.float32)  # (K, 3)

    # segment of every point, and its fraction u along it
    rel_s = (knots_ns - stamp_ns) * 1e-9
    n_seg = len(knots_ns) - 1
    seg = np.searchsorted(rel_s[1:-1], t, side="right")  # in [0, n_seg - 1]
    span = rel_s[1:] - rel_s[:-1]
    u = np.clip((t - rel_s[:-1][seg].astype(np.float32)) / span[seg].astype(np.float32), 0, 1)

    x_b = np.asarray(xyz, dtype=np.float32) @ r_e.T.astype(np.float32) + p_e.astype(np.float32)
    order: np.ndarray | None = None
    if n_seg == 1 or bool((seg[1:] >= seg[:-1]).all()):  # time-ordered sweeps need no sort
        bounds = np.searchsorted(seg, np.arange(n_seg + 1))
        xs, us = x_b, u
    else:
        # group points by segment (a radix sort on 16-bit keys)
        order = np.argsort(seg.astype(np.int16 if n_seg < 2**15 else np.int64), kind="stable")
        bounds = np.concatenate([[0], np.cumsum(np.bincount(seg, minlength=n_seg))])
        xs, us = x_b[order], u[order]
    res = np.empty_like(xs)
    for k in range(n_seg):
        s0, s1 = int(bounds[k]), int(bounds[k + 1])
        if s0 == s1:
            continue
        x, uk = xs[s0:s1], us[s0:s1, None]
        if angle[k] > _MIN_ANGLE:
            n_ax = axis[k].astype(np.float32)
            nx, ny, nz = axis[k]
            skew = np.array([[0.0, -nz, ny], [nz, 0.0, -nx], [-ny, nx, 0.0]], dtype=np.float32)
            a = uk * np.float32(angle[k])
            c = np.cos(a)
            x = c * x + np.sin(a) * (x @ skew.T) + ((1 - c) * (x @ n_ax)[:, None]) * n_ax
        res[s0:s1] = x @ m_k[k].T + uk * d_k[k] + b_k[k].astype(np.float32)
    if order is None:
        return res
    out = np.empty_like(res)
    out[order] = res
    return out
