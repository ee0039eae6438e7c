"""Occupancy evidence from registered scans: ground estimate, hits, beam passes.

Two passes over the scans: the first collects a coarse per-cell minimum z (the
ground estimate), the second classifies each point by its height above that
ground and accumulates per-cell evidence:

- ``hits``: scans with an obstacle point (height band) in the cell;
- ``passes``: scans whose beams crossed the cell before reaching the first
  obstacle (a vectorized polar ray traversal, see :meth:`add_scan`). With
  ``beam_pass_height_m`` set, a beam counts only where it runs at most that high
  above the ground: a beam that passes over a low rock is no evidence that the
  rock's cells are clear;
- ``ground``: scans with a ground point in the cell.

A cell is occupied when hits are frequent enough against passes, free when
crossed or seen as ground, unknown otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN


@dataclass(frozen=True)
class EvidenceConfig:
    """Knobs of the evidence accumulation (a sub-part of the map config)."""

    resolution_m: float
    obstacle_z_min_m: float
    obstacle_z_max_m: float
    ground_tolerance_m: float
    ground_cell_m: float
    ground_window_m: float
    max_range_m: float
    min_range_m: float
    azimuth_bins: int
    free_margin_m: float
    min_hits: int
    occupied_ratio: float
    align_range_m: float
    align_tolerance_m: float
    align_min_points: int
    beam_pass_height_m: float | None = None


def grid_extent(
    xy: np.ndarray, pad_m: float, resolution_m: float
) -> tuple[np.ndarray, tuple[int, int]]:
    """Origin (2,) and shape (rows, cols) of a grid covering ``xy`` (N, 2) padded by ``pad_m``."""
    lo = np.floor((xy.min(axis=0) - pad_m) / resolution_m) * resolution_m
    hi = xy.max(axis=0) + pad_m
    cols, rows = np.ceil((hi - lo) / resolution_m).astype(np.int64) + 1
    return lo.astype(np.float64), (int(rows), int(cols))


class OccupancyEvidence:
    """Per-cell evidence on a fixed grid (``[iy, ix]``, origin at the lower-left corner)."""

    def __init__(self, cfg: EvidenceConfig, origin: np.ndarray, shape: tuple[int, int]) -> None:
        self.cfg = cfg
        self.origin = np.asarray(origin, dtype=np.float64)
        self.shape = shape
        self.hits = np.zeros(shape, dtype=np.int32)
        self.passes = np.zeros(shape, dtype=np.int32)
        self.ground = np.zeros(shape, dtype=np.int32)
        ratio = cfg.ground_cell_m / cfg.resolution_m
        self._gshape = (int(np.ceil(shape[0] / ratio)) + 1, int(np.ceil(shape[1] / ratio)) + 1)
        self._gmin = np.full(self._gshape, np.inf, dtype=np.float64)
        self._ground_z: np.ndarray | None = None
        self._build_polar_window()
        # range bins of the height-aware traversal (finer than a cell); the 2-D
        # traversal compares ranges directly and needs none
        self._range_step = cfg.resolution_m / 2
        self._n_range = int(np.ceil(cfg.max_range_m / self._range_step)) + 2
        self._win_ridx = np.zeros((0, 0), dtype=np.int32)
        if cfg.beam_pass_height_m is not None:
            self._win_ridx = np.minimum(
                np.floor(self._win_range / self._range_step).astype(np.int32), self._n_range - 1
            )

    # -- geometry helpers -------------------------------------------------

    def _build_polar_window(self) -> None:
        # one lookup for every scan: azimuth bin and range of each cell around the sensor
        res = self.cfg.resolution_m
        r_cells = int(np.ceil(self.cfg.max_range_m / res))
        off = np.arange(-r_cells, r_cells + 1)
        dy, dx = np.meshgrid(off * res, off * res, indexing="ij")
        self._win = r_cells
        self._win_range = np.hypot(dx, dy).astype(np.float32)
        az = np.arctan2(dy, dx)
        nb = self.cfg.azimuth_bins
        self._win_bin = (np.floor((az + np.pi) / (2 * np.pi) * nb).astype(np.int64) % nb).astype(
            np.int32
        )

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat cell indices of (N, 2) points and which points fall inside the grid."""
        ij = np.floor((xy - self.origin) / self.cfg.resolution_m).astype(np.int64)
        ix, iy = ij[:, 0], ij[:, 1]
        ok = (ix >= 0) & (ix < self.shape[1]) & (iy >= 0) & (iy < self.shape[0])
        return iy[ok] * self.shape[1] + ix[ok], ok

    def _in_range(self, sensor: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = pts[:, :2] - sensor[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        ok = (r >= self.cfg.min_range_m) & (r <= self.cfg.max_range_m) & np.isfinite(r)
        return ok, r

    # -- pass 1: ground ---------------------------------------------------

    def add_ground_candidates(self, sensor: np.ndarray, pts: np.ndarray) -> None:
        """Pass 1: fold (N, 3) odom-frame points of one scan into the coarse min-z grid."""
        ok, _ = self._in_range(sensor, pts)
        p = pts[ok]
        g = np.floor((p[:, :2] - self.origin) / self.cfg.ground_cell_m).astype(np.int64)
        inside = (
            (g[:, 0] >= 0)
            & (g[:, 0] < self._gshape[1])
            & (g[:, 1] >= 0)
            & (g[:, 1] < self._gshape[0])
        )
        flat = g[inside, 1] * self._gshape[1] + g[inside, 0]
        np.minimum.at(self._gmin.reshape(-1), flat, p[inside, 2].astype(np.float64))

    def finish_ground(self) -> None:
        """Turn the coarse minima into a smooth ground surface.

        A grey opening (erosion, then dilation) wider than any obstacle footprint
        removes the tops of obstacles seen without the ground around them while
        keeping slopes (an opening preserves planar ramps). Unobserved cells are
        left out of both steps so that occlusion shadows behind an obstacle do not
        inherit its top; cells with nothing observed nearby take the nearest value.
        """
        g = self._gmin
        if not np.isfinite(g).any():
            self._ground_z = np.zeros_like(g)
            return
        w = max(1, round(self.cfg.ground_window_m / self.cfg.ground_cell_m))
        eroded = ndimage.grey_erosion(g, size=(w, w), mode="nearest")  # inf only if all unseen
        eroded[~np.isfinite(eroded)] = -np.inf
        opened = ndimage.grey_dilation(eroded, size=(w, w), mode="nearest")
        hole = ~np.isfinite(opened)
        if hole.any():
            _, (iy, ix) = ndimage.distance_transform_edt(hole, return_indices=True)
            opened = opened[iy, ix]
        self._ground_z = opened

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        """Ground z at (N, 2) odom-frame points (bilinear in the coarse surface)."""
        if self._ground_z is None:
            raise RuntimeError("finish_ground() must run before ground_height()")
        c = (xy - self.origin) / self.cfg.ground_cell_m - 0.5
        return np.asarray(
            ndimage.map_coordinates(self._ground_z, [c[:, 1], c[:, 0]], order=1, mode="nearest")
        )

    # -- pass 2: evidence -------------------------------------------------

    def add_scan(self, sensor: np.ndarray, pts: np.ndarray) -> None:
        """Pass 2: accumulate one scan's evidence.

        Args:
            sensor: (3,) sensor origin in the odom frame.
            pts: (N, 3) the scan's points in the odom frame.
        """
        cfg = self.cfg
        ok, r = self._in_range(sensor, pts)
        p, r = pts[ok], r[ok]
        h, sensor_h = self._height_above_ground(sensor, p, r)
        obstacle = (h >= cfg.obstacle_z_min_m) & (h <= cfg.obstacle_z_max_m)
        ground = np.abs(h) <= cfg.ground_tolerance_m

        cells, _ = self._cells(p[obstacle, :2])
        self.hits.reshape(-1)[np.unique(cells)] += 1
        cells, _ = self._cells(p[ground, :2])
        self.ground.reshape(-1)[np.unique(cells)] += 1

        # polar free space: per azimuth bin, beams are free up to the first obstacle
        # (less a margin), and no further than the farthest ground/obstacle return
        nb = cfg.azimuth_bins
        d = p[:, :2] - sensor[:2]
        b = (
            np.floor((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * nb).astype(np.int64)
        ) % nb
        first_obstacle = np.full(nb, np.inf)
        np.minimum.at(first_obstacle, b[obstacle], r[obstacle])
        seen = np.zeros(nb)
        use = obstacle | ground
        np.maximum.at(seen, b[use], r[use])
        empty = seen == 0
        if cfg.beam_pass_height_m is not None:
            self._add_low_passes(sensor, b, r, h, sensor_h, first_obstacle, empty)
            return
        free_r = np.minimum(first_obstacle - cfg.free_margin_m, seen)
        # a bin between two beams' azimuths gets the shorter of its neighbours' ranges
        free_r[empty] = np.minimum(np.roll(free_r, 1), np.roll(free_r, -1))[empty]
        self._add_passes(sensor, free_r.astype(np.float32))

    def _add_low_passes(
        self,
        sensor: np.ndarray,
        b: np.ndarray,
        r: np.ndarray,
        h: np.ndarray,
        sensor_h: float,
        first_obstacle: np.ndarray,
        empty: np.ndarray,
    ) -> None:
        """Beam passes where each beam runs low enough to have hit an obstacle.

        Along a beam the height above the ground goes linearly from the sensor's
        (``sensor_h``) to its return's (``h``); the beam clears the ranges where that
        height is at most ``beam_pass_height_m``, up to its return and short of the
        bin's first obstacle. With the sensor above that height, a beam whose return
        lies above it too (upward beams, obstacle faces) clears nothing. Each bin's
        cleared ranges are a union of intervals, kept as a (bins, range steps) table.
        """
        cfg = self.cfg
        lim = float(cfg.beam_pass_height_m)  # type: ignore[arg-type]
        # where the line from (0, sensor_h) to (r, h) crosses height lim
        cross = r * (sensor_h - lim) / np.where(sensor_h == h, np.inf, sensor_h - h)
        # a return off the ground (an obstacle's foot below the band too) stops its beam
        # the margin short of it; a ground return's beam is clear up to it
        reach = np.where(np.abs(h) > cfg.ground_tolerance_m, r - cfg.free_margin_m, r)
        if sensor_h > lim:  # descending beams: low from the crossing to the return
            use = h <= lim
            start, stop = cross[use], reach[use]
        else:  # low from the sensor, to the return or to where a rising beam crosses
            use = np.ones(r.shape, dtype=bool)
            start = np.zeros(int(use.sum()))
            stop = np.where(h > lim, cross, reach)
        bl = b[use]
        end = np.minimum(stop, first_obstacle[bl] - cfg.free_margin_m)
        step = self._range_step
        k0 = np.ceil(start / step).astype(np.int64)
        k1 = np.minimum(np.floor(end / step).astype(np.int64) + 1, self._n_range - 1)
        keep = k1 > k0
        nb, nr = cfg.azimuth_bins, self._n_range
        diff = np.zeros(nb * nr, dtype=np.int32)
        np.add.at(diff, bl[keep] * nr + k0[keep], 1)
        np.add.at(diff, bl[keep] * nr + k1[keep], -1)
        table = np.cumsum(diff.reshape(nb, nr), axis=1) > 0
        # a bin between two beams' azimuths is clear where both neighbours are
        table[empty] = (np.roll(table, 1, axis=0) & np.roll(table, -1, axis=0))[empty]
        y0, y1, x0, x1, sl = self._window(sensor)
        if y0 >= y1:
            return
        self.passes[y0:y1, x0:x1] += table[self._win_bin[sl], self._win_ridx[sl]]

    def _height_above_ground(
        self, sensor: np.ndarray, p: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Heights above the ground surface of each point and of the sensor, aligned.

        The surface mixes every visit of a place; a scan whose registered height or
        tilt is off by a few centimetres would lift its ground returns into the
        obstacle band. A plane fitted to the scan's near ground residuals (dense
        rings) takes that offset out before classifying.
        """
        cfg = self.cfg
        h: np.ndarray = p[:, 2] - self.ground_height(p[:, :2])
        sensor_h = float(sensor[2] - self.ground_height(sensor[None, :2])[0])
        near = r <= cfg.align_range_m
        if near.sum() < cfg.align_min_points:
            return h, sensor_h
        cand = near & (np.abs(h - np.median(h[near])) <= cfg.align_tolerance_m)
        if cand.sum() < cfg.align_min_points:
            return h, sensor_h
        d = p[cand, :2] - sensor[:2]
        a = np.column_stack([d, np.ones(d.shape[0])])
        coef, *_ = np.linalg.lstsq(a, h[cand], rcond=None)
        dd = p[:, :2] - sensor[:2]
        return np.asarray(h - (dd @ coef[:2] + coef[2])), sensor_h - float(coef[2])

    def _window(self, sensor: np.ndarray) -> tuple[int, int, int, int, tuple[slice, slice]]:
        """Grid rows/cols (y0, y1, x0, x1) of the polar window around the sensor, and
        the matching slice of the window (y0 >= y1 when the sensor is off the grid)."""
        res = self.cfg.resolution_m
        cy, cx = np.floor((sensor[1::-1] - self.origin[::-1]) / res).astype(np.int64)
        w = self._win
        y0, y1 = max(cy - w, 0), min(cy + w + 1, self.shape[0])
        x0, x1 = max(cx - w, 0), min(cx + w + 1, self.shape[1])
        if x0 >= x1:
            y1 = y0
        sl = (slice(y0 - (cy - w), y1 - (cy - w)), slice(x0 - (cx - w), x1 - (cx - w)))
        return int(y0), int(y1), int(x0), int(x1), sl

    def _add_passes(self, sensor: np.ndarray, free_r: np.ndarray) -> None:
        y0, y1, x0, x1, sl = self._window(sensor)
        if y0 >= y1:
            return
        free = self._win_range[sl] < free_r[self._win_bin[sl]]
        self.passes[y0:y1, x0:x1] += free

    # -- result -------------------------------------------------------------

    def classify(self) -> np.ndarray:
        """uint8 grid: 100 occupied, 0 free, 255 unknown."""
        cfg = self.cfg
        occupied = (self.hits >= cfg.min_hits) & (
            self.hits >= cfg.occupied_ratio * (self.hits + self.passes)
        )
        free = ~occupied & ((self.passes > 0) | (self.ground > 0))
        grid = np.full(self.shape, UNKNOWN, dtype=np.uint8)
        grid[free] = FREE
        grid[occupied] = OCCUPIED
        return grid


def inflate(
    grid: np.ndarray,
    resolution_m: float,
    inflation_m: float,
    clearance_weight: float,
    clearance_decay_m: float,
    unknown_is_lethal: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Lethal mask and clearance cost of an occupancy grid.

    ``lethal`` = cells whose centre lies within ``inflation_m`` of an occupied
    cell centre (plus unknown cells when ``unknown_is_lethal``); ``cost`` =
    ``clearance_weight * exp(-(d - inflation_m) / clearance_decay_m)`` beyond it,
    ``inf`` on lethal cells.
    """
    near, cost = _inflation(
        grid == OCCUPIED, resolution_m, inflation_m, clearance_weight, clearance_decay_m
    )
    lethal = near | (grid == UNKNOWN) if unknown_is_lethal else near
    return lethal, np.where(lethal, np.inf, cost).astype(np.float32)


def _inflation(
    occupied: np.ndarray,
    resolution_m: float,
    inflation_m: float,
    clearance_weight: float,
    clearance_decay_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Cells within ``inflation_m`` of an occupied cell, and the clearance cost everywhere."""
    if occupied.any():
        dist = np.asarray(ndimage.distance_transform_edt(~occupied)) * resolution_m
    else:
        dist = np.full(occupied.shape, np.inf)
    with np.errstate(over="ignore"):  # a small decay overflows exp and the cast: inf, as meant
        cost = (clearance_weight * np.exp(-(dist - inflation_m) / clearance_decay_m)).astype(
            np.float32
        )
    return dist <= inflation_m, cost


def with_obstacles(
    grid: np.ndarray,
    lethal: np.ndarray,
    cost: np.ndarray,
    extra: np.ndarray,
    resolution_m: float,
    inflation_m: float,
    clearance_weight: float,
    clearance_decay_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An inflated grid with the cells of the bool mask ``extra`` made occupied as well.

    The extra cells are inflated the same way as :func:`inflate` inflates occupied ones,
    and combined with the existing ``lethal`` and ``cost`` (the larger cost wins), so
    nothing that was lethal becomes passable.

    Returns:
        The new grid, lethal mask and cost.
    """
    grid = np.where(extra, np.uint8(OCCUPIED), grid).astype(np.uint8)
    if not extra.any():
        return grid, lethal.copy(), cost.copy()
    near, extra_cost = _inflation(
        extra, resolution_m, inflation_m, clearance_weight, clearance_decay_m
    )
    new_lethal = lethal | near
    new_cost = np.maximum(cost, extra_cost)
    new_cost = np.where(new_lethal, np.inf, new_cost).astype(np.float32)
    return grid, new_lethal, new_cost
