"""The teleoperator's route: a wander over the tiles, with detours, loops, swerves and stops.

The operator walks the world's tile graph at random: from the open start tile to
a nearby tile (unvisited ones first, the challenge tiles first of those), now and
then back to one already seen, and always through the tile's gates, in whichever
direction comes first or, on a revisit, the other way round. So the drive loops,
turns, comes back to places and passes them in both directions.

Legs are planned with Dijkstra (scipy's compiled csgraph) on one routing graph of
the whole world, built once, whose cells keep the robot's radius plus a margin
from every obstacle, with a cost that grows near obstacles so the route keeps to
the middle of passages; each search stops at a cost bound a little above the
straight-line distance. The result is a smooth polyline sampled every
``ROUTE_STEP_M``, with the operator's habits put in: wide sideways detours and
full loops (so the driven path is much longer than the shortest one), stretches
with room on both sides marked for hard swerves, which the driver performs by
steering, a cruise speed per stretch and a few stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from pipeline.sim.world import CHALLENGE_CLASSES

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
SWERVE_MIN_SPEED_MPS = 0.8
WALK_REACH = 2  # the next tile is at most this many tiles away (Chebyshev)
CHALLENGE_BOOST = 25.0  # a tile of a challenge class not yet seen: this much likelier
NARROW_CLASSES = ("building", "corridor")  # the tiles with passages narrower than 2 m
FIRST_BOOST = 5.0  # the narrow ones, then clutter, are likelier still until seen
STOP_CLEAR_M = 8.0  # no stop this close to the route's ends or another stop
MAX_LEGS = 5000


@dataclass
class Route:
    """A route polyline plus what was put into it (for tests and the manifest)."""

    xy: np.ndarray  # (N, 2) world metres, ROUTE_STEP_M apart
    events: list[tuple[str, float]]  # (kind, arc length in m where it starts)
    swerve: np.ndarray | None = None  # (N,) bool: the driver swerves hard here
    speed: np.ndarray | None = None  # (N,) the operator's cruise speed here, m/s
    stops: list[tuple[int, float]] = field(default_factory=list)  # (point index, seconds)
    visits: list[int] = field(default_factory=list)  # the tiles passed, in order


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


class Router:
    """Cheapest 8-connected paths on the routing grid of the whole world (built once)."""

    def __init__(self, cl: Clearance) -> None:
        self.cl = cl
        clear = cl.coarse
        free = clear > cl.limit
        self.shape: tuple[int, int] = (int(free.shape[0]), int(free.shape[1]))
        hh, ww = free.shape
        cost = 1.0 + CENTRE_COST * np.exp(-(clear - cl.limit) / CENTRE_DECAY_M)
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
        # one triangle of the symmetric graph; the searches treat it as undirected
        self.graph = coo_matrix(
            (np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))),
            shape=(hh * ww, hh * ww),
        ).tocsr()
        self.any_free = bool(free.any())
        # the gates are chosen clear, but snap them onto the free set to be safe
        _, (self.ny, self.nx) = ndimage.distance_transform_edt(~free, return_indices=True)

    def _node(self, p: np.ndarray) -> int:
        iy, ix = self.cl.coarse_cell(p)
        row, col = int(self.ny[iy, ix]), int(self.nx[iy, ix])
        return row * self.shape[1] + col

    def leg(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """Cheapest path a -> b as routing-cell centres, or None if unreachable."""
        if not self.any_free:
            return None
        src, dst = self._node(a), self._node(b)
        # a search bounded a little above the straight distance explores only the
        # neighbourhood of the leg; widen it if the way round is longer
        straight = float(np.hypot(*(np.asarray(b) - np.asarray(a))))
        for limit in (1.6 * straight + 10.0, 3.0 * straight + 40.0, np.inf):
            dist, pred = dijkstra(
                self.graph, directed=False, indices=src, return_predecessors=True, limit=limit
            )
            if np.isfinite(dist[dst]):
                break
        else:
            return None
        chain = [dst]
        while chain[-1] != src:
            chain.append(int(pred[chain[-1]]))
        cells = np.array(chain[::-1])
        ww = self.shape[1]
        return np.asarray(self.cl.coarse_center(cells // ww, cells % ww))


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


def _next_tile(
    world: World,
    cur: int,
    prev: int | None,
    visited: set[int],
    revisit_prob: float,
    rng: np.random.Generator,
) -> int:
    """The next tile of the operator's wander over the tile graph."""
    cells = np.asarray(world.tile_cells)
    ring = np.max(np.abs(cells - cells[cur]), axis=1)
    near = [j for j in range(len(cells)) if 1 <= ring[j] <= WALK_REACH]
    fresh = [j for j in near if j not in visited]
    seen = [j for j in near if j in visited and j != prev]
    if seen and (not fresh or rng.random() < revisit_prob):
        pool = seen
        wts = np.exp(-(ring[pool] - 1.0))
    elif fresh:
        pool = fresh
        # a challenge class not seen yet draws the operator (the subset needs them all)
        seen_kinds = {world.tiles[j] for j in visited}
        todo = set(CHALLENGE_CLASSES) - seen_kinds
        # a narrow passage first (the rarest situation in the data), then clutter
        first: set[str] = set()
        for group in (NARROW_CLASSES, ("clutter",)):
            if not seen_kinds & set(group):
                first = set(group)
                break
        boost = [
            CHALLENGE_BOOST * (FIRST_BOOST if world.tiles[j] in first else 1.0)
            if world.tiles[j] in todo
            else 1.0
            for j in pool
        ]
        wts = np.exp(-(ring[pool] - 1.0)) * np.asarray(boost)
    else:
        # everything around has been seen: head for the nearest tile not yet seen
        far = [j for j in range(len(cells)) if j not in visited]
        if not far:
            far = [j for j in range(len(cells)) if j != cur]
        d = ring[far]
        pool = [j for j, dj in zip(far, d, strict=True) if dj == d.min()]
        wts = np.ones(len(pool))
    return int(pool[int(rng.choice(len(pool), p=wts / wts.sum()))])


def _speeds(arc: np.ndarray, cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    """The operator's cruise speed per stretch of route, each stretch its own.

    Stretches come in groups of five whose speeds fall one each in the low third
    and the middle third and three in the top third of ``speed_range_mps``, in
    random order, each held for ``speed_stretch_s``: every minute or so the pace
    spans the whole range, and the operator is brisk more often than slow (more
    ground covered per second).
    """
    lo, hi = cfg.speed_range_mps
    third = (hi - lo) / 3
    speed = np.empty(len(arc))
    s0 = 0.0
    bands: list[int] = []
    while s0 <= arc[-1]:
        if not bands:
            bands = [0, 1, 2, 2, 2]
            rng.shuffle(bands)
        v0 = lo + bands.pop() * third
        v = float(rng.uniform(v0, v0 + third))
        # a pace is held for a while, not for a distance: slow stretches are short ones
        s1 = s0 + v * float(rng.uniform(*cfg.speed_stretch_s))
        speed[(arc >= s0) & (arc < s1)] = v
        s0 = s1
    return speed


def _stops(
    arc: np.ndarray, busy: np.ndarray, cfg: SimConfig, rng: np.random.Generator
) -> list[tuple[int, float]]:
    """Stops (the operator looks around), about ``100 / stops_per_100m`` m apart.

    Gaps are 0.5-1.5 times the mean, so even a short drive has its first stop
    early; stops keep off the route's ends and the manoeuvres.
    """
    if cfg.stops_per_100m <= 0:
        return []
    gap = 100.0 / cfg.stops_per_100m
    ok = ~busy & (arc > STOP_CLEAR_M) & (arc < arc[-1] - STOP_CLEAR_M)
    stops: list[tuple[int, float]] = []
    s = STOP_CLEAR_M + float(rng.uniform(0.0, gap))
    while s < arc[-1]:
        cand = np.flatnonzero(ok & (arc >= s))
        if not len(cand):
            break
        i = int(cand[0])
        stops.append((i, float(rng.uniform(*cfg.stop_s))))
        s = float(arc[i]) + gap * float(rng.uniform(0.5, 1.5))
    return stops


def plan_route(
    world: World,
    cfg: SimConfig,
    length_m: float,
    rng: np.random.Generator,
    clearance: Clearance | None = None,
) -> Route:
    """A route of at least ``length_m`` (when the world allows): a wander through the tiles."""
    cl = clearance if clearance is not None else Clearance(world, cfg)
    router = Router(cl)
    gates = [[np.asarray(g, dtype=np.float64) for g in tile] for tile in world.gates]
    pieces: list[np.ndarray] = []
    tags: list[np.ndarray] = []
    marks: list[tuple[str, np.ndarray]] = []
    total = 0.0
    tile, prev = 0, None
    visits, visited = [0], {0}
    last_dir = {0: False}  # the direction each tile was last passed in (True: reversed)
    fresh_run = 0  # new tiles since the last revisit
    pending = list(gates[0][1:])
    cur = gates[0][0]
    for _ in range(MAX_LEGS):
        if total >= length_m:
            break
        if not pending:
            # the longer since the last revisit, the likelier the next one
            p_back = min(cfg.revisit_prob * fresh_run, 1.0)
            nxt = _next_tile(world, tile, prev, visited, p_back, rng)
            fresh_run = 0 if nxt in visited else fresh_run + 1
            g = gates[nxt]
            if nxt in last_dir:
                rev = not last_dir[nxt]  # a revisit passes the other way
            else:
                rev = bool(np.hypot(*(g[-1] - cur)) < np.hypot(*(g[0] - cur)))
            last_dir[nxt] = rev
            pending = list(g[::-1] if rev else g)
            prev, tile = tile, nxt
            visits.append(nxt)
            visited.add(nxt)
        target = pending.pop(0)
        leg = router.leg(cur, target)
        if leg is None or len(leg) < 2:
            continue
        leg = _smooth(cl, np.concatenate([cur[None], leg, target[None]]))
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
        return Route(xy=np.repeat(gates[0][0][None], 2, axis=0), events=[], visits=[0])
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
    speed = _speeds(arc, cfg, rng)
    # a swerve needs pace to be hard
    speed[swerve_mask] = np.maximum(speed[swerve_mask], SWERVE_MIN_SPEED_MPS)
    stops = _stops(arc, busy, cfg, rng)
    events = [(kind, float(arc[int(np.argmin(np.hypot(*(xy - p).T)))])) for kind, p in marks]
    events += [("stop", float(arc[i])) for i, _ in stops]
    events.sort(key=lambda e: e[1])
    return Route(xy=xy, events=events, swerve=swerve_mask, speed=speed, stops=stops, visits=visits)
