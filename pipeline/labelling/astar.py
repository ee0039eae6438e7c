"""Shortest paths on the inflated cost grid: the A* label planner of DESIGN §4.

Grid graph. Cells are ``[iy, ix]``; a cell is passable when it is not lethal. Moves
are 8-connected; a diagonal move is allowed only when both orthogonal cells beside
it are passable too, so a path never squeezes between two lethal cells that touch at
a corner. A move between cells ``a`` and ``b`` costs ``length * (1 + (cost[a] +
cost[b]) / 2)`` with ``length`` 1 or sqrt(2) in cells: the grid's clearance cost
per unit of travel, averaged over the two cells so the graph is undirected and a
search from the goal gives the same distances as one from the start.

Search. Both :func:`astar` and :class:`GridGraph` run scipy's compiled Dijkstra
(``scipy.sparse.csgraph``) rather than a Python A* loop. With non-negative costs
Dijkstra returns the same optimal cost as A* with the admissible octile heuristic
(the heuristic only prunes the search; it cannot change the optimum), and at C
speed the whole search is faster than a Python A* that expands fewer cells.
A search from a goal gives the paths from every start at once, which is how the
labeller shares one search among all anchors heading for the same goal.

Exact cropping. Every step costs at least its length, so a path of cost ``C``
stays inside the ellipse ``|p - s| + |p - g| <= C``, whose bounding box lies within
``(s + g) / 2 +- C / 2``. :func:`astar` searches a crop and grows it until it holds
that box (or the whole grid), so cropping never changes the answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

if TYPE_CHECKING:
    from collections.abc import Sequence

SQRT2 = math.sqrt(2.0)
# first crop margin around the start/goal box, as a fraction of their distance (and a floor)
_CROP_FRACTION = 0.25
_CROP_MIN_CELLS = 16
# candidate look-ahead offsets tried at once when string-pulling (then refined)
_PULL_OFFSETS = np.unique(np.round(np.geomspace(1, 4096, 40)).astype(np.int64))
# candidates tried between two visible/blocked geometric offsets when refining
_PULL_REFINE = 8

Box = tuple[int, int, int, int]  # y0, y1, x0, x1 (half-open)


_NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _edges(passable: np.ndarray, weight: np.ndarray) -> sp.csr_matrix:
    """Directed adjacency (both directions of every move) of an 8-connected grid.

    Built straight into CSR arrays, row by row in node order, without a COO sort.
    """
    h, w = passable.shape
    n = h * w
    pad = np.zeros((h + 2, w + 2), dtype=bool)
    pad[1:-1, 1:-1] = passable
    wpad = np.zeros((h + 2, w + 2))
    wpad[1:-1, 1:-1] = weight
    node = np.arange(n, dtype=np.int32 if 9 * n < 2**31 else np.int64)
    data = np.empty((8, n))
    indices = np.empty((8, n), dtype=node.dtype)
    valid = np.empty((8, n), dtype=bool)
    here = pad[1:-1, 1:-1].ravel()
    wh = weight.ravel()
    for k, (dy, dx) in enumerate(_NEIGHBOURS):
        there = pad[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx].ravel()
        ok = here & there
        length = 1.0
        if dy and dx:
            # no corner cutting: both cells beside the diagonal must be passable
            ok &= pad[1 + dy : h + 1 + dy, 1 : w + 1].ravel()
            ok &= pad[1 : h + 1, 1 + dx : w + 1 + dx].ravel()
            length = SQRT2
        wt = wpad[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx].ravel()
        data[k] = length * (1.0 + 0.5 * (wh + wt))
        indices[k] = node + (dy * w + dx)
        valid[k] = ok
    keep = valid.T.ravel()
    indptr = np.concatenate([[0], np.cumsum(valid.sum(axis=0))]).astype(node.dtype)
    return sp.csr_matrix((data.T.ravel()[keep], indices.T.ravel()[keep], indptr), shape=(n, n))


@dataclass
class GridGraph:
    """The search graph of one (cropped) grid; build once, search many times.

    Attributes:
        box: the crop ``(y0, y1, x0, x1)`` in the full grid's cells.
        passable: (h, w) bool of the crop.
        csgraph: the directed sparse adjacency (both directions of every move).
    """

    box: Box
    passable: np.ndarray
    csgraph: sp.csr_matrix

    @classmethod
    def build(cls, cost: np.ndarray, lethal: np.ndarray, box: Box | None = None) -> GridGraph:
        """Graph of ``cost``/``lethal`` restricted to ``box`` (the whole grid when None)."""
        h, w = lethal.shape
        y0, y1, x0, x1 = box if box is not None else (0, h, 0, w)
        y0, x0 = max(y0, 0), max(x0, 0)
        y1, x1 = min(y1, h), min(x1, w)
        c = np.asarray(cost[y0:y1, x0:x1], dtype=np.float64)
        passable = ~np.asarray(lethal[y0:y1, x0:x1], dtype=bool) & np.isfinite(c)
        weight = np.where(passable, c, 0.0)
        return cls((y0, y1, x0, x1), passable, _edges(passable, weight))

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.passable.shape[0]), int(self.passable.shape[1]))

    def node(self, cells: np.ndarray) -> np.ndarray:
        """Node ids of (..., 2) full-grid cells (must lie inside ``box``)."""
        cells = np.asarray(cells, dtype=np.int64)
        return np.asarray(
            (cells[..., 0] - self.box[0]) * self.shape[1] + (cells[..., 1] - self.box[2])
        )

    def contains(self, cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells, dtype=np.int64)
        y0, y1, x0, x1 = self.box
        return (
            (cells[..., 0] >= y0)
            & (cells[..., 0] < y1)
            & (cells[..., 1] >= x0)
            & (cells[..., 1] < x1)
        )

    def search(
        self, source: tuple[int, int], limit: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances and predecessors of every node from full-grid cell ``source``."""
        dist, pred = dijkstra(
            self.csgraph,
            directed=True,
            indices=int(self.node(np.asarray(source))),
            return_predecessors=True,
            limit=limit,
        )
        return np.asarray(dist), np.asarray(pred)

    def paths_to(
        self, goal: tuple[int, int], starts: np.ndarray, limit: float = np.inf
    ) -> tuple[list[np.ndarray | None], np.ndarray]:
        """Optimal paths from every start to one goal, from a single search.

        Args:
            goal: full-grid cell (iy, ix) of the goal.
            starts: (K, 2) full-grid start cells.
            limit: search no further than this cost; starts beyond it get None
                (distances within the limit are exact).

        Returns:
            Per start a (L, 2) int64 cell path from the start to the goal (or None
            when unreachable within ``limit``), and the (K,) path costs (inf if none).
        """
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        dist, pred = self.search(goal, limit)
        k = len(starts)
        inside = self.contains(starts)
        nodes = np.where(inside, self.node(np.where(inside[:, None], starts, self.box[::2])), 0)
        cost = np.where(inside, dist[nodes], np.inf)
        reached = np.isfinite(cost)
        paths: list[np.ndarray | None] = [None] * k
        if not reached.any():
            return paths, cost
        # walk the predecessor tree from all reached starts at once (one numpy step per cell)
        cur = nodes[reached].copy()
        trail = [cur.copy()]
        while True:
            step = pred[cur]
            moving = step >= 0
            if not moving.any():
                break
            cur = np.where(moving, step, cur)
            trail.append(np.where(moving, cur, -1))
        walk = np.stack(trail, axis=1)  # (reached, steps); -1 after a path has arrived
        width = self.shape[1]
        for row, k_idx in enumerate(np.flatnonzero(reached)):
            seq = walk[row]
            seq = seq[seq >= 0]
            paths[k_idx] = np.stack(
                [seq // width + self.box[0], seq % width + self.box[2]], axis=1
            ).astype(np.int64)
        return paths, cost


def _clip_box(box: Box, shape: tuple[int, int]) -> Box:
    return (max(box[0], 0), min(box[1], shape[0]), max(box[2], 0), min(box[3], shape[1]))


def _ellipse_box(start: tuple[int, int], goal: tuple[int, int], cost: float) -> Box:
    """Box holding every cell a path of ``cost`` between ``start`` and ``goal`` can visit."""
    cy = 0.5 * (start[0] + goal[0])
    cx = 0.5 * (start[1] + goal[1])
    r = 0.5 * cost + 1.0
    return (math.floor(cy - r), math.ceil(cy + r) + 1, math.floor(cx - r), math.ceil(cx + r) + 1)


def _covers(outer: Box, inner: Box, shape: tuple[int, int]) -> bool:
    inner = _clip_box(inner, shape)
    return (
        outer[0] <= inner[0]
        and outer[1] >= inner[1]
        and outer[2] <= inner[2]
        and outer[3] >= inner[3]
    )


def paths_to_goal(
    cost: np.ndarray,
    lethal: np.ndarray,
    goal: tuple[int, int],
    starts: np.ndarray,
    *,
    margin: int = _CROP_MIN_CELLS,
) -> tuple[list[np.ndarray | None], np.ndarray, int]:
    """Optimal paths from many starts to one goal, sharing one search from the goal.

    The search runs on the bounding box of the starts and the goal grown by
    ``margin`` cells. A start whose optimal path could leave that crop (its ellipse
    box, module docstring) or that the crop does not connect is searched again on a
    crop that covers what it needs, so every returned path is optimal on the full grid.

    Args:
        cost: (H, W) clearance cost per unit of travel.
        lethal: (H, W) bool.
        goal: (iy, ix) goal cell (passable).
        starts: (K, 2) start cells (passable).
        margin: first crop margin in cells.

    Returns:
        Per start a (L, 2) int64 cell path start → goal or None when unreachable,
        the (K,) path costs in cell units (inf when unreachable), and the number
        of searches run.
    """
    shape = (int(lethal.shape[0]), int(lethal.shape[1]))
    full: Box = (0, shape[0], 0, shape[1])
    starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    k = len(starts)
    pts = np.vstack([starts, np.asarray(goal, dtype=np.int64)[None, :]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    box = _clip_box(
        (
            int(lo[0]) - margin,
            int(hi[0]) + margin + 1,
            int(lo[1]) - margin,
            int(hi[1]) + margin + 1,
        ),
        shape,
    )
    paths: list[np.ndarray | None] = [None] * k
    costs = np.full(k, np.inf)
    todo = np.arange(k)
    searches = 0
    while len(todo):
        graph = GridGraph.build(cost, lethal, box)
        got, got_cost = graph.paths_to(goal, starts[todo])
        searches += 1
        if box == full:
            for i, p, c in zip(todo, got, got_cost, strict=True):
                paths[i], costs[i] = p, c
            break
        need: list[Box] = []
        redo: list[int] = []
        for i, p, c in zip(todo, got, got_cost, strict=True):
            s = (int(starts[i, 0]), int(starts[i, 1]))
            if p is None:
                # unreachable inside the crop says nothing about the full grid
                need.append(full)
                redo.append(int(i))
                continue
            want = _ellipse_box(s, goal, float(c))
            if _covers(box, want, shape):
                paths[i], costs[i] = p, c
            else:
                need.append(_clip_box(want, shape))
                redo.append(int(i))
        if not redo:
            break
        todo = np.asarray(redo, dtype=np.int64)
        box = (
            min(b[0] for b in need),
            max(b[1] for b in need),
            min(b[2] for b in need),
            max(b[3] for b in need),
        )
    return paths, costs, searches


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
        window: restrict the search to this ``(y0, y1, x0, x1)`` box (half-open). When
            None the search crops automatically and grows the crop until the result
            is the optimum over the whole grid.

    Returns:
        (K, 2) int64 cells (iy, ix) from start to goal inclusive, or None when the goal
        is unreachable (or an endpoint is lethal or off the grid).
    """
    lethal = np.asarray(lethal, dtype=bool)
    shape = (int(lethal.shape[0]), int(lethal.shape[1]))
    s = (int(start[0]), int(start[1]))
    g = (int(goal[0]), int(goal[1]))
    for p in (s, g):
        if not (0 <= p[0] < shape[0] and 0 <= p[1] < shape[1]) or lethal[p]:
            return None
        if not math.isfinite(float(cost[p])):
            return None
    if s == g:
        return np.array([s], dtype=np.int64)
    if window is not None:
        box = _clip_box(window, shape)
        graph = GridGraph.build(cost, lethal, box)
        if not (graph.contains(np.array(s)) and graph.contains(np.array(g))):
            return None
        paths, _ = graph.paths_to(g, np.array([s]))
        return paths[0]
    d = math.hypot(s[0] - g[0], s[1] - g[1])
    margin = max(_CROP_MIN_CELLS, math.ceil(_CROP_FRACTION * d))
    found, _, _ = paths_to_goal(cost, lethal, g, np.array([s]), margin=margin)
    return found[0]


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
