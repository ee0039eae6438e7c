"""The teleoperator's route: gate to gate on the true grid, with detours, loops and swerves.

Legs are planned with Dijkstra (scipy's compiled csgraph) on a coarse routing
grid whose cells keep the robot's radius plus a margin from every obstacle, with
a cost that grows near obstacles so the route keeps to the middle of passages.
The result is a smooth polyline sampled every ``ROUTE_STEP_M``, with the
operator's habits put in: wide sideways detours and full loops (so the driven
path is much longer than the shortest one), and stretches with room on both
sides marked for hard swerves, which the driver performs by steering.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

if TYPE_CHECKING:
    from pipeline.sim.config import SimConfig
    from pipeline.sim.world import World

ROUTE_STEP_M = 0.1
CROP_MARGIN_M = 20.0  # a leg is planned inside the bounding box of its ends plus this
SMOOTH_SIGMA_M = 0.6
CENTRE_COST = 3.0  # extra cost per metre right at the clearance limit
CENTRE_DECAY_M = 0.6
DETOUR_BASE_M = (5.0, 7.0)  # the stretch of route a detour replaces
DETOUR_OFFSET_M = (4.0, 6.0)  # how far sideways it goes
LOOP_RADIUS_M = (1.8, 2.5)
SWERVE_ROOM_M = 0.9  # clearance beyond the robot's own a swerve stretch needs
SWERVE_TRIES = 12


@dataclass
class Route:
    """A route polyline plus what was put into it (for tests and the manifest)."""

    xy: np.ndarray  # (N, 2) world metres, ROUTE_STEP_M apart
    events: list[tuple[str, float]]  # (kind, arc length in m where it starts)
    swerve: np.ndarray | None = None  # (N,) bool: the driver swerves hard here


class Clearance:
    """Distance to the nearest blocking cell, on the world grid and the routing grid."""

    def __init__(self, world: World, cfg: SimConfig) -> None:
        blocked = world.blocked(cfg.band_low_m, cfg.band_high_m)
        self.res = world.resolution
        self.origin = world.origin
        self.fine = (ndimage.distance_transform_edt(~blocked) * self.res).astype(np.float32)
        k = max(round(cfg.route_resolution_m / self.res), 1)
        h, w = blocked.shape
        hc, wc = h // k, w // k
        self.k = k
        self.rres = self.res * k
        self.coarse = self.fine[: hc * k, : wc * k].reshape(hc, k, wc, k).min(axis=(1, 3))
        self.limit = cfg.robot_radius_m + cfg.route_margin_m

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Clearance (m) at (…, 2) world points (nearest fine cell)."""
        ij = np.floor((np.asarray(xy) - self.origin) / self.res).astype(np.int64)
        h, w = self.fine.shape
        return np.asarray(self.fine[np.clip(ij[..., 1], 0, h - 1), np.clip(ij[..., 0], 0, w - 1)])

    def coarse_cell(self, xy: np.ndarray) -> tuple[int, int]:
        ij = np.floor((np.asarray(xy) - self.origin) / self.rres).astype(np.int64)
        h, w = self.coarse.shape
        return int(np.clip(ij[1], 0, h - 1)), int(np.clip(ij[0], 0, w - 1))

    def coarse_center(self, iy: np.ndarray, ix: np.ndarray) -> np.ndarray:
        return np.stack(
            [self.origin[0] + (ix + 0.5) * self.rres, self.origin[1] + (iy + 0.5) * self.rres],
            axis=-1,
        )


def _plan_leg(cl: Clearance, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Cheapest 8-connected path a -> b on the routing grid, or None if unreachable."""
    h, w = cl.coarse.shape
    ay, ax = cl.coarse_cell(a)
    by, bx = cl.coarse_cell(b)
    m = int(np.ceil(CROP_MARGIN_M / cl.rres))
    y0, y1 = max(min(ay, by) - m, 0), min(max(ay, by) + m + 1, h)
    x0, x1 = max(min(ax, bx) - m, 0), min(max(ax, bx) + m + 1, w)
    clear = cl.coarse[y0:y1, x0:x1]
    free = clear > cl.limit
    # the gates are chosen clear, but snap them onto the free set to be safe
    if not free.any():
        return None
    _, (ny, nx) = ndimage.distance_transform_edt(~free, return_indices=True)
    sa = (int(ny[ay - y0, ax - x0]), int(nx[ay - y0, ax - x0]))
    sb = (int(ny[by - y0, bx - x0]), int(nx[by - y0, bx - x0]))
    cost = 1.0 + CENTRE_COST * np.exp(-(clear - cl.limit) / CENTRE_DECAY_M)
    hh, ww = free.shape
    idx = np.arange(hh * ww).reshape(hh, ww)
    rows, cols, wts = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ys0, ys1 = max(0, -dy), hh - max(0, dy)
        xs0, xs1 = max(0, -dx), ww - max(0, dx)
        u = (slice(ys0, ys1), slice(xs0, xs1))
        v = (slice(ys0 + dy, ys1 + dy), slice(xs0 + dx, xs1 + dx))
        ok = free[u] & free[v]
        step = np.hypot(dy, dx) * cl.rres
        rows.append(idx[u][ok])
        cols.append(idx[v][ok])
        wts.append((0.5 * (cost[u] + cost[v]) * step)[ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    wt = np.concatenate(wts)
    graph = coo_matrix(
        (np.concatenate([wt, wt]), (np.concatenate([r, c]), np.concatenate([c, r]))),
        shape=(hh * ww, hh * ww),
    ).tocsr()
    src, dst = int(idx[sa]), int(idx[sb])
    dist, pred = dijkstra(graph, indices=src, return_predecessors=True)
    if not np.isfinite(dist[dst]):
        return None
    chain = [dst]
    while chain[-1] != src:
        chain.append(int(pred[chain[-1]]))
    cells = np.array(chain[::-1])
    iy, ix = cells // ww + y0, cells % ww + x0
    return np.asarray(cl.coarse_center(iy, ix))


def resample(xy: np.ndarray, step: float = ROUTE_STEP_M) -> np.ndarray:
    """Resample a polyline evenly by arc length."""
    if len(xy) < 2:
        return np.asarray(xy, dtype=np.float64)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    s, xy = s[keep], xy[keep]
    n = max(int(np.ceil(s[-1] / step)), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def _smooth(cl: Clearance, xy: np.ndarray) -> np.ndarray:
    """Round the grid path's corners the way a driver would, never losing clearance."""
    raw = resample(xy)
    sm = ndimage.gaussian_filter1d(raw, SMOOTH_SIGMA_M / ROUTE_STEP_M, axis=0, mode="nearest")
    bad = cl.at(sm) <= cl.limit
    sm[bad] = raw[bad]
    return resample(sm)


def _clear_path(cl: Clearance, xy: np.ndarray, extra: float = 0.0) -> bool:
    return bool(np.all(cl.at(resample(xy)) > cl.limit + extra))


def _normals(xy: np.ndarray) -> np.ndarray:
    d = np.gradient(xy, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return np.stack([-d[:, 1], d[:, 0]], axis=1)


Edit = tuple[np.ndarray, int, int]  # the new polyline and the [start, end) it changed


def _try_detour(cl: Clearance, xy: np.ndarray, rng: np.random.Generator) -> Edit | None:
    """Replace a short stretch by a wide sideways bow, so the driven path is much longer."""
    base = float(rng.uniform(*DETOUR_BASE_M))
    n_base = int(base / ROUTE_STEP_M)
    if len(xy) < n_base + 21:
        return None
    i = int(rng.integers(10, len(xy) - n_base - 10))
    p, q = xy[i], xy[i + n_base]
    side = float(rng.choice([-1.0, 1.0]))
    nrm = _normals(xy)[i + n_base // 2]
    for off in (float(rng.uniform(*DETOUR_OFFSET_M)), DETOUR_OFFSET_M[0]):
        d = 0.5 * (p + q) + side * off * nrm
        t = np.linspace(0.0, 1.0, 40)[:, None]
        # a quadratic Bezier through the sideways point: smooth, not a sharp V
        ctrl = 2 * d - 0.5 * (p + q)
        bow = (1 - t) ** 2 * p + 2 * (1 - t) * t * ctrl + t**2 * q
        if _clear_path(cl, bow, extra=0.1):
            bow = resample(bow)
            return np.concatenate([xy[:i], bow, xy[i + n_base + 1 :]]), i, i + len(bow)
    return None


def _try_loop(cl: Clearance, xy: np.ndarray, rng: np.random.Generator) -> Edit | None:
    """Insert one full circle beside the route (the operator circles to look around)."""
    if len(xy) < 40:
        return None
    i = int(rng.integers(10, len(xy) - 10))
    radius = float(rng.uniform(*LOOP_RADIUS_M))
    side = float(rng.choice([-1.0, 1.0]))
    p = xy[i]
    tang = xy[i + 1] - xy[i - 1]
    tang /= max(float(np.linalg.norm(tang)), 1e-9)
    nrm = np.array([-tang[1], tang[0]]) * side
    centre = p + radius * nrm
    # start at p heading along the route and go round once (left loops counter-clockwise)
    a0 = np.arctan2(p[1] - centre[1], p[0] - centre[0])
    ang = a0 + side * np.linspace(0.0, 2 * np.pi, int(2 * np.pi * radius / ROUTE_STEP_M))
    circle = centre + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    if not _clear_path(cl, circle, extra=0.2):
        return None
    return np.concatenate([xy[:i], circle, xy[i + 1 :]]), i, i + len(circle)


def _find_swerve(
    cl: Clearance, xy: np.ndarray, busy: np.ndarray, rng: np.random.Generator, length_m: float
) -> tuple[int, int] | None:
    """A stretch of route with room either side for hard swerves, clear of other manoeuvres."""
    n = int(length_m / ROUTE_STEP_M)
    if len(xy) < n + 21:
        return None
    i = int(rng.integers(10, len(xy) - n - 10))
    if busy[i - 10 : i + n + 10].any():
        return None
    if not np.all(cl.at(xy[i : i + n]) > cl.limit + SWERVE_ROOM_M):
        return None
    return i, i + n


def plan_route(
    world: World,
    cfg: SimConfig,
    length_m: float,
    rng: np.random.Generator,
    clearance: Clearance | None = None,
) -> Route:
    """A route of at least ``length_m`` (when the world allows) through the tiles' gates."""
    cl = clearance if clearance is not None else Clearance(world, cfg)
    gates = [np.asarray(g, dtype=np.float64) for tile in world.gates for g in tile]
    # the gates are in tour order; drive the tour, then back along it, as often as needed
    seq = list(range(len(gates)))
    order = list(seq)
    while len(order) < 4 * len(seq):
        order += seq[::-1][1:] + seq[1:]
    pieces: list[np.ndarray] = []
    tags: list[np.ndarray] = []
    marks: list[tuple[str, np.ndarray]] = []
    total = 0.0
    cur = gates[order[0]]
    for gi in order[1:]:
        if total >= length_m:
            break
        leg = _plan_leg(cl, cur, gates[gi])
        if leg is None or len(leg) < 2:
            continue
        leg = _smooth(cl, np.concatenate([cur[None], leg, gates[gi][None]]))
        if not _clear_path(cl, leg):
            # the snapped gate itself was too close: start the leg on the grid path instead
            leg = leg[cl.at(leg) > cl.limit]
            if len(leg) < 2:
                continue
        tag = np.zeros(len(leg), dtype=bool)
        # the operator's habits, applied to this leg
        for kind, prob in (("detour", cfg.detour_prob), ("loop", cfg.loop_prob)):
            if rng.random() >= prob:
                continue
            got = _try_detour(cl, leg, rng) if kind == "detour" else _try_loop(cl, leg, rng)
            if got is not None and not tag[max(got[1] - 10, 0) : got[1] + 10].any():
                leg, i0, i1 = got
                tail = tag[len(tag) - (len(leg) - i1) :]
                tag = np.concatenate([tag[:i0], np.ones(i1 - i0, dtype=bool), tail])
                marks.append((kind, leg[i0].copy()))
        pieces.append(leg)
        tags.append(tag)
        total += float(np.sum(np.hypot(*np.diff(leg, axis=0).T)))
        cur = leg[-1]
    if not pieces:
        return Route(xy=np.repeat(gates[0][None], 2, axis=0), events=[])
    raw = np.concatenate(pieces)
    xy = resample(raw)
    s_raw = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(raw, axis=0).T))])
    s_new = np.linspace(0.0, s_raw[-1], len(xy))
    busy = np.interp(s_new, s_raw, np.concatenate(tags).astype(np.float64)) > 0
    # hard swerves are long (they fill an expert segment), so they go on the whole route;
    # the driver does them by steering, so the route only marks where there is room
    swerves: list[tuple[int, int]] = []
    for _ in range(int(rng.poisson(cfg.swerves_per_100m * total / 100.0))):
        for _attempt in range(SWERVE_TRIES):
            span = _find_swerve(cl, xy, busy, rng, cfg.swerve_length_m)
            if span is not None:
                busy[span[0] : span[1]] = True
                swerves.append(span)
                marks.append(("swerve", xy[span[0]].copy()))
                break
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    swerve_mask = np.zeros(len(xy), dtype=bool)
    for i0, i1 in swerves:
        swerve_mask[i0:i1] = True
    events = [(kind, float(arc[int(np.argmin(np.hypot(*(xy - p).T)))])) for kind, p in marks]
    events.sort(key=lambda e: e[1])
    return Route(xy=xy, events=events, swerve=swerve_mask)
