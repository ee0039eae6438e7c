"""Shortest paths on the inflated cost grid: the A* label planner of DESIGN §4.

Grid graph. Cells are ``[iy, ix]``; a cell is passable when it is not lethal and its
cost is finite. Moves are 8-connected; a diagonal move is allowed only when both
orthogonal cells beside it are passable too, so a path never squeezes between two
lethal cells that touch at a corner. A move between cells ``a`` and ``b`` costs
``length * (1 + (cost[a] + cost[b]) / 2)`` with ``length`` 1 or sqrt(2) in cells: the
grid's clearance cost per unit of travel, averaged over the two cells so the graph is
undirected and a search from the goal gives the same distances as one from the start.

Search. :class:`GridSearch` runs A* on the implicit grid (no graph is built: the
neighbours of a cell are found by index arithmetic on a grid padded with one
impassable cell all round), compiled with numba. The heuristic is the octile distance
to the nearest target times the smallest per-unit cost ``1 + min(cost)``: every move
costs at least that much per cell of octile length, so the heuristic is consistent and
A* returns the same optimal cost as Dijkstra while expanding only the cells whose
``g + h`` does not exceed it. One search from a goal runs until every given start is
closed, so it gives the optimal path of each start to that goal at once (how the
labeller shares one search among the anchors heading for the same goal). The work
arrays are kept between searches and stamped with a run number, so a search touches
only the cells it expands. Each thread has its own work arrays, so searches on one
grid may run in several threads at once (the kernel releases the GIL).

Without numba (not installed) the same kernel runs as plain Python: correct, slow.
"""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

SQRT2 = math.sqrt(2.0)
# candidate look-ahead offsets tried at once when string-pulling (then refined)
_PULL_OFFSETS = np.unique(np.round(np.geomspace(1, 4096, 40)).astype(np.int64))
# candidates tried between two visible/blocked geometric offsets when refining
_PULL_REFINE = 8

Box = tuple[int, int, int, int]  # y0, y1, x0, x1 (half-open)


def _jit(fn: Callable[..., Any]) -> Callable[..., Any]:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a runtime dependency
        return fn
    compiled: Callable[..., Any] = numba.njit(cache=True, nogil=True)(fn)
    return compiled


def _astar_kernel(
    weight: np.ndarray,
    width: int,
    source: int,
    targets: np.ndarray,
    hscale: float,
    lm: np.ndarray,
    lm_t: np.ndarray,
    full: bool,
    gval: np.ndarray,
    parent: np.ndarray,
    mark: np.ndarray,
    run: int,
) -> np.ndarray:
    """A* over the padded flat grid ``weight`` (inf = impassable) from ``source`` until
    every target is closed (``full``: until every reachable cell is); returns the (T,)
    costs (inf when unreachable).

    The heuristic to target ``k`` is the larger of ``hscale`` times the octile distance
    and the landmark bounds ``|lm[v, l] - lm_t[k, l]|`` (exact distances from landmark
    ``l`` on a grid whose costs are nowhere higher, so lower bounds by the triangle
    inequality); to several targets, the smallest of those. Each part is consistent,
    and so are their max and min.

    ``mark[n] == 2 * run`` means ``n`` is open this run (``gval``/``parent`` valid),
    ``2 * run + 1`` that it is closed. The open list is a binary heap on two arrays
    (f, node) with lazy deletion.
    """
    nt = targets.shape[0]
    costs = np.full(nt, np.inf)
    ty = targets // width
    tx = targets % width
    remaining = 0
    for k in range(nt):
        if weight[targets[k]] < np.inf:
            remaining += 1
    if (remaining == 0 and not full) or not weight[source] < np.inf:
        return costs
    nl = lm.shape[1]
    steps = np.array([1, -1, width, -width, width + 1, width - 1, 1 - width, -1 - width])
    # the two orthogonal neighbours a diagonal move must keep free (0 for straight moves)
    side_a = np.array([0, 0, 0, 0, width, width, -width, -width])
    side_b = np.array([0, 0, 0, 0, 1, -1, 1, -1])
    length = np.array([1.0, 1.0, 1.0, 1.0, SQRT2, SQRT2, SQRT2, SQRT2])
    d = SQRT2 - 1.0
    open_mark = 2 * run
    closed_mark = 2 * run + 1
    cap = 1 << 14
    kf = np.empty(cap)
    kv = np.empty(cap, dtype=np.int64)
    gval[source] = 0.0
    parent[source] = -1
    mark[source] = open_mark
    kf[0] = 0.0
    kv[0] = source
    size = 1
    while size > 0:
        u = kv[0]
        # pop: sift the last entry down from the root (hole method)
        size -= 1
        if size > 0:
            lf = kf[size]
            lv = kv[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and kf[c + 1] < kf[c]:
                    c += 1
                if kf[c] >= lf:
                    break
                kf[i] = kf[c]
                kv[i] = kv[c]
                i = c
            kf[i] = lf
            kv[i] = lv
        if mark[u] == closed_mark:
            continue  # a stale entry: the node was closed from a cheaper one
        mark[u] = closed_mark
        g = gval[u]
        for k in range(nt):
            if targets[k] == u:
                costs[k] = g
                remaining -= 1
        if remaining <= 0 and not full:
            break
        wu = weight[u]
        for j in range(8):
            v = u + steps[j]
            wv = weight[v]
            if not wv < np.inf or mark[v] == closed_mark:
                continue
            if j >= 4 and not (weight[u + side_a[j]] < np.inf and weight[u + side_b[j]] < np.inf):
                continue
            ng = g + length[j] * 0.5 * (wu + wv)
            if mark[v] != open_mark or ng < gval[v]:
                gval[v] = ng
                parent[v] = u
                mark[v] = open_mark
                vy = v // width
                vx = v - vy * width
                best = np.inf
                for k in range(nt):
                    ay = abs(vy - ty[k])
                    ax = abs(vx - tx[k])
                    hk = hscale * (max(ay, ax) + d * min(ay, ax))
                    for m in range(nl):
                        a = lm[v, m]
                        b = lm_t[k, m]
                        if a < np.inf and b < np.inf:
                            dl = abs(a - b)
                            if dl > hk:
                                hk = dl
                    if hk < best:
                        best = hk
                if nt == 0:
                    best = 0.0
                if size == cap:
                    cap *= 2
                    kf2 = np.empty(cap)
                    kv2 = np.empty(cap, dtype=np.int64)
                    kf2[:size] = kf[:size]
                    kv2[:size] = kv[:size]
                    kf = kf2
                    kv = kv2
                key = ng + best
                i = size
                size += 1
                while i > 0:
                    p = (i - 1) >> 1
                    if kf[p] <= key:
                        break
                    kf[i] = kf[p]
                    kv[i] = kv[p]
                    i = p
                kf[i] = key
                kv[i] = v
    return costs


def _walk_kernel(parent: np.ndarray, node: int) -> np.ndarray:
    """Flat nodes from ``node`` along ``parent`` to the search's source (parent -1)."""
    n = 1
    cur = node
    while parent[cur] >= 0:
        cur = parent[cur]
        n += 1
    out = np.empty(n, dtype=np.int64)
    cur = node
    for i in range(n):
        out[i] = cur
        cur = parent[cur]
    return out


_astar = _jit(_astar_kernel)
_walk = _jit(_walk_kernel)


class _Work:
    """The per-cell work arrays of searches on grids of one padded size."""

    def __init__(self, n: int) -> None:
        self.gval = np.zeros(n)
        self.parent = np.full(n, -1, dtype=np.int32)
        self.mark = np.zeros(n, dtype=np.int32)
        self.run = 0


class _Works:
    """One :class:`_Work` per thread (made on the thread's first search), shared by a
    grid and its patched copies."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._local = threading.local()

    def get(self) -> _Work:
        work: _Work | None = getattr(self._local, "work", None)
        if work is None:
            work = _Work(self.n)
            self._local.work = work
        return work


class GridSearch:
    """A* on one cost grid (module docstring); build once, search many times.

    Attributes:
        shape: (H, W) of the grid.
        weight: (H + 2, W + 2) float64 per-cell cost ``1 + cost`` padded with one
            impassable cell all round, inf where impassable.
        hscale: the smallest per-unit move cost, the heuristic's factor.
    """

    def __init__(self, cost: np.ndarray, lethal: np.ndarray) -> None:
        c = np.asarray(cost, dtype=np.float64)
        h, w = c.shape
        passable = ~np.asarray(lethal, dtype=bool) & np.isfinite(c)
        self.shape = (int(h), int(w))
        self.weight = np.full((h + 2, w + 2), np.inf)
        self.weight[1:-1, 1:-1] = np.where(passable, 1.0 + c, np.inf)
        finite = self.weight[1:-1, 1:-1][passable]
        self.hscale = float(finite.min()) if finite.size else 1.0
        self._flat = self.weight.reshape(-1)
        self._works = _Works(self.weight.size)
        self.landmarks = np.zeros((self.weight.size, 0))
        self._lock = threading.Lock()
        self.searches = 0  # paths_to calls on this grid, from any thread

    def add_landmarks(self, seeds: np.ndarray, k: int) -> None:
        """Distance fields from ``k`` landmarks, a sharper heuristic for later searches.

        The landmarks are the (S, 2) ``seeds`` cells first, then each next one the cell
        farthest (by the smallest distance) from those chosen so far. Each costs one
        search of the whole component; labels do not change (the search stays exact).
        """
        fields: list[np.ndarray] = []
        seeds = np.asarray(seeds, dtype=np.int64).reshape(-1, 2)
        width = self.shape[1] + 2
        cell = (int(seeds[0, 0]), int(seeds[0, 1])) if len(seeds) else (0, 0)
        for i in range(max(k, 0)):
            field = self._full(cell)
            if not np.isfinite(field).any():
                break
            fields.append(field)
            if i + 1 < len(seeds):
                cell = (int(seeds[i + 1, 0]), int(seeds[i + 1, 1]))
                continue
            near = np.min(np.stack(fields), axis=0)
            near[~np.isfinite(near)] = -1.0
            node = int(np.argmax(near))
            cell = (node // width - 1, node % width - 1)
        if fields:
            self.landmarks = np.ascontiguousarray(np.stack(fields, axis=1))

    def _full(self, cell: tuple[int, int]) -> np.ndarray:
        """Exact distances from ``cell`` to every cell (inf where unreachable)."""
        work = self._works.get()
        work.run += 1
        source = int(self._nodes(np.asarray(cell))[0])
        _astar(
            self._flat, self.shape[1] + 2, source, np.zeros(0, dtype=np.int64), self.hscale,
            np.zeros((self.weight.size, 0)), np.zeros((0, 0)), True,
            work.gval, work.parent, work.mark, work.run,
        )  # fmt: skip
        return np.where(work.mark == 2 * work.run + 1, work.gval, np.inf)

    def patched(self, box: Box, cost: np.ndarray, lethal: np.ndarray) -> GridSearch:
        """A copy whose cells in ``box`` take ``cost``/``lethal`` (the window's arrays).

        The landmark fields are kept when no cell gets cheaper (then they are still
        lower bounds), and dropped otherwise.
        """
        y0, y1, x0, x1 = box
        out = GridSearch.__new__(GridSearch)
        out.shape = self.shape
        out.weight = self.weight.copy()
        c = np.asarray(cost, dtype=np.float64)
        ok = ~np.asarray(lethal, dtype=bool) & np.isfinite(c)
        win = (slice(y0 + 1, y1 + 1), slice(x0 + 1, x1 + 1))
        new = np.where(ok, 1.0 + c, np.inf)
        cheaper = bool((new < self.weight[win]).any())
        out.weight[win] = new
        finite = new[ok]
        out.hscale = min(self.hscale, float(finite.min())) if finite.size else self.hscale
        out._flat = out.weight.reshape(-1)
        out._works = self._works  # shared: the run number keeps their searches apart
        out._lock = threading.Lock()
        out.searches = 0
        out.landmarks = self.landmarks if not cheaper else np.zeros((out.weight.size, 0))
        return out

    def _nodes(self, cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        h, w = self.shape
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
        # off-grid cells map onto the padding (impassable)
        c = np.where(inside[:, None], cells + 1, 0)
        return np.asarray(c[:, 0] * (w + 2) + c[:, 1], dtype=np.int64)

    def paths_to(
        self, goal: tuple[int, int], starts: np.ndarray
    ) -> tuple[list[np.ndarray | None], np.ndarray]:
        """Optimal paths from every start to one goal, from a single search.

        Args:
            goal: cell (iy, ix) of the goal.
            starts: (K, 2) start cells.

        Returns:
            Per start a (L, 2) int64 cell path from the start to the goal (None when
            unreachable, lethal or off the grid), and the (K,) path costs (inf if none).
        """
        targets = self._nodes(starts)
        source = int(self._nodes(np.asarray(goal))[0])
        work = self._works.get()
        work.run += 1
        with self._lock:
            self.searches += 1
        costs = np.asarray(
            _astar(
                self._flat,
                self.shape[1] + 2,
                source,
                targets,
                self.hscale,
                self.landmarks,
                np.ascontiguousarray(self.landmarks[targets]),
                False,
                work.gval,
                work.parent,
                work.mark,
                work.run,
            )
        )
        width = self.shape[1] + 2
        paths: list[np.ndarray | None] = []
        for t, c in zip(targets, costs, strict=True):
            if not math.isfinite(float(c)):
                paths.append(None)
                continue
            seq = np.asarray(_walk(work.parent, int(t)))
            paths.append(np.stack([seq // width - 1, seq % width - 1], axis=1).astype(np.int64))
        return paths, costs


def paths_to_goal(
    cost: np.ndarray, lethal: np.ndarray, goal: tuple[int, int], starts: np.ndarray
) -> tuple[list[np.ndarray | None], np.ndarray]:
    """Optimal paths from many starts to one goal, sharing one search from the goal.

    Returns:
        Per start a (L, 2) int64 cell path start → goal or None when unreachable, and
        the (K,) path costs in cell units (inf when unreachable).
    """
    return GridSearch(cost, lethal).paths_to(goal, starts)


def astar(
    cost: np.ndarray,
    lethal: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    window: Box | None = None,
) -> np.ndarray | None:
    """Optimal 8-connected path on a cost grid (see the module docstring for the model).

    Args:
        cost: (H, W) float clearance cost per unit of travel (inf where lethal).
        lethal: (H, W) bool, cells the path never enters.
        start: (iy, ix) start cell.
        goal: (iy, ix) goal cell.
        window: restrict the search to this ``(y0, y1, x0, x1)`` box (half-open).

    Returns:
        (K, 2) int64 cells (iy, ix) from start to goal inclusive, or None when the goal
        is unreachable (or an endpoint is lethal or off the grid).
    """
    lethal = np.asarray(lethal, dtype=bool)
    shape = (int(lethal.shape[0]), int(lethal.shape[1]))
    s = (int(start[0]), int(start[1]))
    g = (int(goal[0]), int(goal[1]))
    y0, y1, x0, x1 = (0, shape[0], 0, shape[1]) if window is None else window
    y0, x0 = max(y0, 0), max(x0, 0)
    y1, x1 = min(y1, shape[0]), min(x1, shape[1])
    for p in (s, g):
        if not (y0 <= p[0] < y1 and x0 <= p[1] < x1) or lethal[p]:
            return None
        if not math.isfinite(float(cost[p])):
            return None
    if s == g:
        return np.array([s], dtype=np.int64)
    search = GridSearch(cost[y0:y1, x0:x1], lethal[y0:y1, x0:x1])
    paths, _ = search.paths_to((g[0] - y0, g[1] - x0), np.array([[s[0] - y0, s[1] - x0]]))
    path = paths[0]
    return None if path is None else path + np.array([y0, x0], dtype=np.int64)


def path_length_m(cells: np.ndarray, resolution: float) -> float:
    """Euclidean length in metres of a (K, 2) cell path."""
    c = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum() * resolution)


def segments_clear(blocked: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether each straight segment ``a[k] -> b[k]`` (cell coordinates) avoids ``blocked``.

    Coordinates are continuous cell units where cell (iy, ix) spans
    ``[iy, iy + 1) x [ix, ix + 1)``; pass cell centres as ``index + 0.5``. The test is
    exact: the segment is split where it crosses grid lines and the cell of every
    piece is checked, so no clipped corner is missed (a segment that only touches a
    cell at one corner point does not enter it). Off-grid pieces count as blocked.

    Args:
        blocked: (H, W) bool grid.
        a: (K, 2) float segment starts (y, x).
        b: (K, 2) float segment ends (y, x).

    Returns:
        (K,) bool.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
    k = len(a)
    if k == 0:
        return np.zeros(0, dtype=bool)
    d = b - a
    seg_parts = [np.arange(k), np.arange(k)]
    t_parts = [np.zeros(k), np.ones(k)]
    for axis in range(2):
        lo = np.floor(np.minimum(a[:, axis], b[:, axis])).astype(np.int64)
        hi = np.floor(np.maximum(a[:, axis], b[:, axis])).astype(np.int64)
        n = hi - lo  # grid lines crossed on this axis
        if not n.any():
            continue
        seg = np.repeat(np.arange(k), n)
        first = np.concatenate([[0], np.cumsum(n)[:-1]])
        line = lo[seg] + 1 + (np.arange(int(n.sum())) - first[seg])
        t_parts.append((line - a[seg, axis]) / d[seg, axis])
        seg_parts.append(seg)
    seg_all = np.concatenate(seg_parts)
    t_all = np.concatenate(t_parts)
    # t lies in [0, 1]: one float key orders pieces by segment, then along it
    order = np.argsort(seg_all + 0.5 * t_all, kind="stable")
    seg_all, t_all = seg_all[order], t_all[order]
    same = seg_all[1:] == seg_all[:-1]
    mid_seg = seg_all[1:][same]
    mid_t = 0.5 * (t_all[1:][same] + t_all[:-1][same])
    pts = a[mid_seg] + d[mid_seg] * mid_t[:, None]
    cells = np.floor(pts).astype(np.int64)
    h, w = blocked.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
    hit = ~inside
    ok_cells = cells[inside]
    hit[inside] = blocked[ok_cells[:, 0], ok_cells[:, 1]]
    return ~np.bincount(mid_seg, weights=hit.astype(np.float64), minlength=k).astype(bool)


def string_pull(cells: np.ndarray, lethal: np.ndarray) -> np.ndarray:
    """Shortcut a cell path with straight line-of-sight segments on the inflated grid.

    From each kept vertex the path jumps to the farthest later cell that is visible
    along an unbroken run of visible candidates (checked in one vectorized batch at
    geometric offsets, then refined between the last visible and the first blocked
    offset), so every kept segment avoids ``lethal``. The next cell of the input is
    always a valid fallback (consecutive cells are neighbours).

    Args:
        cells: (K, 2) int cell path.
        lethal: (H, W) bool grid the segments must avoid.

    Returns:
        (J, 2) int64 subset of ``cells`` (first and last kept), J <= K.
    """
    return string_pull_many([cells], lethal)[0]


def string_pull_many(paths: Sequence[np.ndarray], lethal: np.ndarray) -> list[np.ndarray]:
    """:func:`string_pull` of many paths at once: one visibility batch per step for all."""
    path = [np.asarray(c, dtype=np.int64).reshape(-1, 2) for c in paths]
    centres = [p.astype(np.float64) + 0.5 for p in path]
    keep: list[list[int]] = [[0] for _ in path]
    cur = [0] * len(path)
    active = [k for k, p in enumerate(path) if len(p) > 2]
    while active:
        # coarse stage: geometric offsets from every active path's current vertex
        cands = []
        for k in active:
            i, last = cur[k], len(path[k]) - 1
            c = i + _PULL_OFFSETS[last - i >= _PULL_OFFSETS]
            cands.append(c if c[-1] == last else np.append(c, last))
        vis_all = _visible(lethal, centres, active, cur, cands)
        refine_k: list[int] = []
        refine_c: list[np.ndarray] = []
        fallback: dict[int, int] = {}
        for k, c, vis in zip(active, cands, vis_all, strict=True):
            run = int(np.argmin(vis)) if not vis.all() else len(vis)
            if run == 0:
                fallback[k] = cur[k] + 1
                continue
            lo = int(c[run - 1])
            hi = int(c[run]) if run < len(c) else lo + 1
            fallback[k] = lo
            if hi - lo > 1:
                refine_k.append(k)
                refine_c.append(
                    np.unique(np.linspace(lo + 1, hi - 1, _PULL_REFINE).astype(np.int64))
                )
        if refine_k:
            for k, c, vis in zip(
                refine_k, refine_c, _visible(lethal, centres, refine_k, cur, refine_c), strict=True
            ):
                run = int(np.argmin(vis)) if not vis.all() else len(vis)
                if run > 0:
                    fallback[k] = int(c[run - 1])
        for k in active:
            cur[k] = fallback[k]
            keep[k].append(cur[k])
        active = [k for k in active if cur[k] < len(path[k]) - 1]
    return [
        np.asarray(p[np.asarray(kp)]) if len(p) > 2 else p.copy()
        for p, kp in zip(path, keep, strict=True)
    ]


def _visible(
    lethal: np.ndarray,
    centres: list[np.ndarray],
    which: list[int],
    cur: list[int],
    cands: list[np.ndarray],
) -> list[np.ndarray]:
    """Visibility from each path's current vertex to its candidates, in one batch."""
    a = np.concatenate(
        [
            np.repeat(centres[k][cur[k] : cur[k] + 1], len(c), axis=0)
            for k, c in zip(which, cands, strict=True)
        ]
    )
    b = np.concatenate([centres[k][c] for k, c in zip(which, cands, strict=True)])
    vis = segments_clear(lethal, a, b)
    return np.split(vis, np.cumsum([len(c) for c in cands])[:-1])


def arc_lengths(path_xy: np.ndarray) -> np.ndarray:
    """Cumulative arc length (K,) of a (K, 2) polyline, starting at 0."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def resample_at(path_xy: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s`` (clipped to the polyline) along a (K, 2) polyline."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    cum = arc_lengths(p)
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, cum[-1])
    # drop zero-length segments so the arc length is strictly increasing for interp
    keep = np.concatenate([[True], np.diff(cum) > 0])
    cum_k, p_k = cum[keep], p[keep]
    if len(cum_k) == 1:
        return np.repeat(p_k, len(s), axis=0)
    return np.stack([np.interp(s, cum_k, p_k[:, 0]), np.interp(s, cum_k, p_k[:, 1])], axis=1)


def cut_and_resample(path_xy: np.ndarray, max_arc_m: float = 15.0, n: int = 16) -> np.ndarray:
    """Cut a polyline at ``max_arc_m`` of arc (or its end) and resample it evenly.

    Args:
        path_xy: (K, 2) polyline starting at the origin of the trajectory.
        max_arc_m: arc length at which to cut.
        n: number of waypoints.

    Returns:
        (n, 2) float64 waypoints at arc lengths ``L * k / n`` for k = 1..n, where
        ``L = min(max_arc_m, total length)``: the first point is excluded, the last
        waypoint is the cut point.
    """
    cum_end = float(arc_lengths(path_xy)[-1])
    length = min(max_arc_m, cum_end)
    return resample_at(path_xy, length * np.arange(1, n + 1) / n)


def polylines_clear(
    lethal: np.ndarray,
    origin: np.ndarray,
    resolution: float,
    lines: Sequence[np.ndarray],
) -> np.ndarray:
    """:func:`polyline_clear` of many world-frame polylines in one batch, (L,) bool."""
    segs_a: list[np.ndarray] = []
    segs_b: list[np.ndarray] = []
    counts: list[int] = []
    o = np.asarray(origin, dtype=np.float64)
    for line in lines:
        c = ((np.asarray(line, dtype=np.float64).reshape(-1, 2) - o) / resolution)[:, ::-1]
        segs_a.append(c[:-1])
        segs_b.append(c[1:])
        counts.append(max(len(c) - 1, 0))
    if not lines or sum(counts) == 0:
        return np.ones(len(lines), dtype=bool)
    ok = segments_clear(lethal, np.concatenate(segs_a), np.concatenate(segs_b))
    owner = np.repeat(np.arange(len(lines)), counts)
    bad = np.bincount(owner, weights=(~ok).astype(np.float64), minlength=len(lines))
    return np.asarray(bad == 0)


def polyline_clear(
    lethal: np.ndarray,
    origin: np.ndarray,
    resolution: float,
    path_xy: Sequence[np.ndarray] | np.ndarray,
) -> bool:
    """Whether a world-frame (K, 2) polyline keeps off ``lethal`` (exact test)."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return True
    # world xy -> continuous (y, x) cell coordinates
    c = ((p - np.asarray(origin, dtype=np.float64)) / resolution)[:, ::-1]
    return bool(segments_clear(lethal, c[:-1], c[1:]).all())
