"""Obstacle points of a sample cloud and path-to-point clearance (DESIGN §6).

One implementation shared by the label stage (labels are planned clear of the
obstacles of the sample's own cloud), the shard stage (which checks that they are)
and ``drift.metrics`` (PCR, ISR and L_coll's obstacle set). Numpy and scipy only.

The obstacle points of a cloud are the points whose height above a local ground
estimate of that same cloud lies in ``[z_min, z_max]``. The ground under a cell is
the lowest point within ``window_cells`` x ``window_cells`` cells of ``cell_m``
around it, so objects wider than one cell still have ground beneath them. The cells
are aligned to the cloud's own frame, so the same cloud gives the same mask
wherever it is computed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class ObstacleBand:
    """Which points of a cloud count as obstacles.

    Attributes:
        z_min: lower edge of the band above the local ground, metres.
        z_max: upper edge of the band above the local ground, metres.
        cell_m: cell of the ground estimate (lowest point per cell).
        window_cells: the ground under a cell is the lowest point within this many
            cells (odd).
    """

    z_min: float = 0.2
    z_max: float = 1.5
    cell_m: float = 1.0
    window_cells: int = 3


@dataclass(frozen=True)
class Clearance:
    """When a path collides with a cloud: the metric's PCR test (params ``metrics``).

    Attributes:
        band: which points are obstacles.
        collision_radius: a path closer than this to an obstacle point collides.
        densify_m: spacing of the points a path is checked at.
    """

    band: ObstacleBand = field(default_factory=ObstacleBand)
    collision_radius: float = 0.3
    densify_m: float = 0.05

    @classmethod
    def from_metrics(cls, metrics: dict[str, Any]) -> Clearance:
        """From the params.yaml ``metrics`` section (missing keys keep their defaults)."""
        d = cls()
        b = d.band
        return cls(
            band=ObstacleBand(
                z_min=float(metrics.get("obstacle_z_min", b.z_min)),
                z_max=float(metrics.get("obstacle_z_max", b.z_max)),
                cell_m=float(metrics.get("ground_cell_m", b.cell_m)),
                window_cells=int(metrics.get("ground_window_cells", b.window_cells)),
            ),
            collision_radius=float(metrics.get("collision_radius", d.collision_radius)),
            densify_m=float(metrics.get("densify_m", d.densify_m)),
        )


def height_above_ground(xyz: np.ndarray, cell_m: float = 1.0, window_cells: int = 3) -> np.ndarray:
    """(N,) height of each point of one (N, 3) cloud above its local ground estimate."""
    from scipy.ndimage import minimum_filter

    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(xyz) == 0:
        return np.zeros(0)
    ij = np.floor(xyz[:, :2] / cell_m).astype(np.int64)
    ij -= ij.min(axis=0)
    shape = (int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1)
    # one flat cell index per point: ufunc.at on a 1-D index is much faster than on two
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    lowest = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(lowest, flat, xyz[:, 2])
    ground = minimum_filter(lowest.reshape(shape), size=window_cells, mode="constant", cval=np.inf)
    return np.asarray(xyz[:, 2] - ground.reshape(-1)[flat])


def obstacle_mask(xyz: np.ndarray, band: ObstacleBand) -> np.ndarray:
    """(N,) bool: the points of one (N, 3) cloud inside the obstacle band."""
    h = height_above_ground(xyz, band.cell_m, band.window_cells)
    return np.asarray((h >= band.z_min) & (h <= band.z_max))


def densify(path: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` metres along the segments of one (P, 2) path, ends included."""
    path = np.asarray(path, dtype=np.float64)
    seg = np.diff(path, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    n = np.maximum(1, np.ceil(seg_len / step).astype(np.int64))
    which = np.repeat(np.arange(len(seg)), n)
    starts = np.cumsum(n) - n
    frac = (np.arange(int(n.sum())) - starts[which]) / n[which]
    pts = path[:-1][which] + seg[which] * frac[:, None]
    return np.concatenate([pts, path[-1:]], axis=0)


def first_hit(
    path: np.ndarray, points_xy: np.ndarray, radius: float, step: float
) -> np.ndarray | None:
    """The first point of one (P, 2) path, densified every ``step``, that lies within
    ``radius`` of a point of ``points_xy``; None where the path is clear."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    dense = densify(path, step)
    # Only points inside the path's box grown by the radius can lie within the radius of
    # a densified point. A tree over those alone (none: the path is clear)
    # answers the same question: building a tree over the whole cloud (~4,500 points)
    # cost most of the time. The margin covers rounding in the box's edges.
    grow = radius + 1e-6
    lo, hi = dense.min(axis=0) - grow, dense.max(axis=0) + grow
    near = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if len(near) == 0:
        return None
    d, _ = cKDTree(near).query(dense, k=1, distance_upper_bound=radius)
    hit = np.flatnonzero(d < radius)
    return np.asarray(dense[hit[0]]) if len(hit) else None


def path_hits(path: np.ndarray, points_xy: np.ndarray, radius: float, step: float) -> bool:
    """Whether one (P, 2) path, densified every ``step``, passes within ``radius`` of a point."""
    return first_hit(path, points_xy, radius, step) is not None
