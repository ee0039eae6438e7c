"""The A* planner: optimality against a brute-force Dijkstra (plain, shared, with landmarks,
on patched grids), string-pulling, resampling."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.labelling.astar import (
    GridSearch,
    arc_lengths,
    astar,
    cut_and_resample,
    path_length_m,
    paths_to_goal,
    segments_clear,
    string_pull,
    string_pull_many,
)


def brute_force_cost(
    cost: np.ndarray, lethal: np.ndarray, s: tuple[int, int], g: tuple[int, int]
) -> float:
    """Textbook Dijkstra over the documented move model (8-connected, no corner cutting)."""
    h, w = lethal.shape
    best = {s: 0.0}
    heap = [(0.0, s)]
    while heap:
        d, (y, x) = heapq.heappop(heap)
        if (y, x) == g:
            return d
        if d > best.get((y, x), math.inf):
            continue
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if not (dy or dx):
                    continue
                yy, xx = y + dy, x + dx
                if not (0 <= yy < h and 0 <= xx < w) or lethal[yy, xx]:
                    continue
                if dy and dx and (lethal[y, xx] or lethal[yy, x]):
                    continue
                c0, c1 = float(cost[y, x]), float(cost[yy, xx])
                nd = d + math.hypot(dy, dx) * (1 + (c0 + c1) / 2)
                if nd < best.get((yy, xx), math.inf):
                    best[(yy, xx)] = nd
                    heapq.heappush(heap, (nd, (yy, xx)))
    return math.inf


def dense_clear(blocked: np.ndarray, a: np.ndarray, b: np.ndarray, step: float = 0.01) -> bool:
    """Independent check: sample every ``step`` cells along each segment."""
    for p, q in zip(a, b, strict=True):
        n = max(int(np.ceil(np.linalg.norm(q - p) / step)), 1) + 1
        pts = np.floor(p + (q - p) * np.linspace(0, 1, n)[:, None]).astype(int)
        if blocked[pts[:, 0], pts[:, 1]].any():
            return False
    return True


def path_cost(cost: np.ndarray, path: np.ndarray) -> float:
    steps = np.diff(path, axis=0)
    length = np.hypot(steps[:, 0], steps[:, 1])
    c = cost[path[:, 0], path[:, 1]].astype(np.float64)
    return float(np.sum(length * (1 + (c[:-1] + c[1:]) / 2)))


def check_moves(lethal: np.ndarray, path: np.ndarray) -> None:
    assert not lethal[path[:, 0], path[:, 1]].any()
    if len(path) == 1:
        return
    steps = np.diff(path, axis=0)
    assert np.abs(steps).max() <= 1 and (np.abs(steps).sum(axis=1) > 0).all()
    assert not lethal[path[:, 0], path[:, 1]].any()
    diag = np.flatnonzero(np.abs(steps).sum(axis=1) == 2)
    for i in diag:
        (y, x), (yy, xx) = path[i], path[i + 1]
        assert not lethal[y, xx] and not lethal[yy, x], "cut a corner"


grids = st.tuples(
    st.integers(2, 14), st.integers(2, 14), st.floats(0.0, 0.45), st.integers(0, 2**31 - 1)
)


@settings(max_examples=60, deadline=None)
@given(grids)
def test_astar_equals_brute_force_dijkstra(spec: tuple[int, int, float, int]) -> None:
    h, w, density, seed = spec
    rng = np.random.default_rng(seed)
    lethal = rng.random((h, w)) < density
    cost = np.where(lethal, np.inf, rng.random((h, w)) * 3).astype(np.float32)
    free = np.argwhere(~lethal)
    if len(free) < 2:
        return
    s = tuple(int(v) for v in free[rng.integers(len(free))])
    g = tuple(int(v) for v in free[rng.integers(len(free))])
    ref = brute_force_cost(cost, lethal, s, g)  # type: ignore[arg-type]
    path = astar(cost, lethal, s, g)  # type: ignore[arg-type]
    if path is None:
        assert math.isinf(ref)
        return
    assert tuple(path[0]) == s and tuple(path[-1]) == g
    check_moves(lethal, path)
    assert path_cost(cost, path) == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_crop_never_changes_the_optimum() -> None:
    # a wall forces a long detour far outside the start/goal bounding box
    lethal = np.zeros((120, 60), dtype=bool)
    lethal[10, 0:59] = True  # open only at the far right end
    cost = np.zeros(lethal.shape, dtype=np.float32)
    s, g = (5, 2), (15, 2)
    path = astar(cost, lethal, s, g)
    assert path is not None
    assert path_cost(cost, path) == pytest.approx(brute_force_cost(cost, lethal, s, g))
    assert path[:, 1].max() == 59


def test_shared_search_equals_single_searches() -> None:
    rng = np.random.default_rng(3)
    lethal = rng.random((80, 80)) < 0.2
    lethal[40, 40] = False
    cost = np.where(lethal, np.inf, rng.random(lethal.shape)).astype(np.float32)
    free = np.argwhere(~lethal)
    starts = free[rng.choice(len(free), 12, replace=False)]
    paths, costs = paths_to_goal(cost, lethal, (40, 40), starts)
    for s, p, c in zip(starts, paths, costs, strict=True):
        ref = brute_force_cost(cost, lethal, (int(s[0]), int(s[1])), (40, 40))
        if p is None:
            assert math.isinf(ref)
            continue
        assert tuple(p[0]) == tuple(s) and tuple(p[-1]) == (40, 40)
        assert c == pytest.approx(ref) and path_cost(cost, p) == pytest.approx(ref)


def test_searches_in_several_threads_match_serial_ones() -> None:
    """One grid searched from 4 threads at once (each with its own work arrays): every
    path and cost equals the same search run alone, and the count covers them all."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(8)
    lethal = rng.random((120, 120)) < 0.15
    cost = np.where(lethal, np.inf, rng.random(lethal.shape)).astype(np.float32)
    free = np.argwhere(~lethal)
    jobs = [
        (tuple(int(v) for v in free[rng.integers(len(free))]), free[rng.choice(len(free), 3)])
        for _ in range(24)
    ]
    serial = GridSearch(cost, lethal)
    want = [serial.paths_to(g, s) for g, s in jobs]
    shared = GridSearch(cost, lethal)
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda job: shared.paths_to(*job), jobs))
    assert shared.searches == len(jobs)
    for (wp, wc), (gp, gc) in zip(want, got, strict=True):
        np.testing.assert_array_equal(wc, gc)
        for a, b in zip(wp, gp, strict=True):
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a, b)


def brute_force_field(cost: np.ndarray, lethal: np.ndarray, s: tuple[int, int]) -> np.ndarray:
    """Every cell's cost from ``s`` by the textbook Dijkstra (inf where unreachable)."""
    h, w = lethal.shape
    out = np.full((h, w), math.inf)
    for y in range(h):
        for x in range(w):
            if not lethal[y, x]:
                out[y, x] = brute_force_cost(cost, lethal, s, (y, x))
    return out


@settings(max_examples=40, deadline=None)
@given(grids, st.integers(0, 3), st.integers(1, 4))
def test_landmark_multi_target_search_equals_brute_force(
    spec: tuple[int, int, float, int], n_landmarks: int, n_targets: int
) -> None:
    """The fast search (landmark heuristic, several targets, work arrays reused across
    runs) returns the reference Dijkstra's cost for every target, on the grid and on a
    patched copy whose costs only grew (the landmarks kept as bounds)."""
    h, w, density, seed = spec
    rng = np.random.default_rng(seed)
    lethal = rng.random((h, w)) < density
    cost = np.where(lethal, np.inf, rng.random((h, w)) * 3).astype(np.float32)
    free = np.argwhere(~lethal)
    if len(free) < 2:
        return
    search = GridSearch(cost, lethal)
    if n_landmarks:
        search.add_landmarks(free[rng.choice(len(free), 1)], n_landmarks)
    for grid_cost, grid_lethal, srch in _with_patch(search, cost, lethal, rng):
        for _ in range(2):
            g = tuple(int(v) for v in free[rng.integers(len(free))])
            starts = free[rng.choice(len(free), min(n_targets, len(free)), replace=False)]
            paths, costs = srch.paths_to(g, starts)  # type: ignore[arg-type]
            ref = brute_force_field(grid_cost, grid_lethal, g)  # type: ignore[arg-type]
            for st_, p, c in zip(starts, paths, costs, strict=True):
                r = ref[st_[0], st_[1]]
                if p is None:
                    assert math.isinf(r)
                    continue
                assert c == pytest.approx(r, rel=1e-9, abs=1e-9)
                assert tuple(p[0]) == tuple(st_) and tuple(p[-1]) == g
                check_moves(grid_lethal, p)
                assert path_cost(grid_cost, p) == pytest.approx(r, rel=1e-9, abs=1e-9)


def _with_patch(
    search: GridSearch, cost: np.ndarray, lethal: np.ndarray, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray, GridSearch]]:
    """The grid itself, and a copy with a window made costlier and partly lethal."""
    h, w = lethal.shape
    y0, x0 = int(rng.integers(h)), int(rng.integers(w))
    y1, x1 = min(h, y0 + 4), min(w, x0 + 4)
    cost2, lethal2 = cost.copy(), lethal.copy()
    cost2[y0:y1, x0:x1] += 2.0
    lethal2[y0:y1, x0:x1] |= rng.random((y1 - y0, x1 - x0)) < 0.3
    cost2 = np.where(lethal2, np.inf, cost2).astype(np.float32)
    patched = search.patched((y0, y1, x0, x1), cost2[y0:y1, x0:x1], lethal2[y0:y1, x0:x1])
    assert patched.landmarks.shape == search.landmarks.shape  # costs only grew: kept
    return [(cost, lethal, search), (cost2, lethal2, patched)]


def test_landmark_fields_are_exact_distances() -> None:
    rng = np.random.default_rng(5)
    lethal = rng.random((30, 30)) < 0.25
    lethal[0, 0] = False
    cost = np.where(lethal, np.inf, rng.random((30, 30))).astype(np.float32)
    search = GridSearch(cost, lethal)
    search.add_landmarks(np.array([[0, 0]]), 2)
    field = search.landmarks[:, 0].reshape(32, 32)[1:-1, 1:-1]
    ref = brute_force_field(cost, lethal, (0, 0))
    np.testing.assert_allclose(field, ref, rtol=1e-9)


def test_unreachable_and_lethal_endpoints_give_none() -> None:
    lethal = np.zeros((10, 10), dtype=bool)
    lethal[:, 5] = True
    cost = np.zeros((10, 10), dtype=np.float32)
    assert astar(cost, lethal, (0, 0), (0, 9)) is None
    assert astar(cost, lethal, (0, 5), (0, 0)) is None
    assert astar(cost, lethal, (0, 0), (20, 0)) is None
    one = astar(cost, lethal, (3, 3), (3, 3))
    assert one is not None and one.tolist() == [[3, 3]]


def test_window_restricts_the_search() -> None:
    lethal = np.zeros((20, 20), dtype=bool)
    lethal[10, 0:19] = True
    cost = np.zeros((20, 20), dtype=np.float32)
    assert astar(cost, lethal, (5, 2), (15, 2)) is not None
    assert astar(cost, lethal, (5, 2), (15, 2), window=(0, 20, 0, 10)) is None


@settings(max_examples=40, deadline=None)
@given(grids)
def test_string_pull_never_crosses_lethal(spec: tuple[int, int, float, int]) -> None:
    h, w, density, seed = spec
    rng = np.random.default_rng(seed)
    lethal = rng.random((h * 3, w * 3)) < density * 0.6
    cost = np.where(lethal, np.inf, 0.0).astype(np.float32)
    free = np.argwhere(~lethal)
    if len(free) < 2:
        return
    s = tuple(int(v) for v in free[rng.integers(len(free))])
    g = tuple(int(v) for v in free[rng.integers(len(free))])
    path = astar(cost, lethal, s, g)  # type: ignore[arg-type]
    if path is None:
        return
    pulled = string_pull(path, lethal)
    assert tuple(pulled[0]) == s and tuple(pulled[-1]) == g
    assert len(pulled) <= len(path)
    # an independent, dense check of every kept segment (every 0.01 cells)
    a = pulled[:-1].astype(float) + 0.5
    b = pulled[1:].astype(float) + 0.5
    assert dense_clear(lethal, a, b)
    assert path_length_m(pulled, 1.0) <= path_length_m(path, 1.0) + 1e-9


def test_string_pull_shortcuts_open_space() -> None:
    lethal = np.zeros((50, 50), dtype=bool)
    path = astar(np.zeros((50, 50), np.float32), lethal, (0, 0), (30, 45))
    assert path is not None
    pulled = string_pull(path, lethal)
    assert len(pulled) == 2


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_segments_clear_agrees_with_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    blocked = rng.random((12, 12)) < 0.15
    a = rng.uniform(0.01, 11.99, (6, 2))
    b = rng.uniform(0.01, 11.99, (6, 2))
    got = segments_clear(blocked, a, b)
    # sampling can only miss a hit, so it may call clear what the exact test blocks
    for i in range(6):
        dense = dense_clear(blocked, a[i : i + 1], b[i : i + 1], step=0.002)
        if got[i]:
            assert dense
        elif dense:
            # a clipped corner thinner than the sampling: a much finer look must find it
            assert not dense_clear(blocked, a[i : i + 1], b[i : i + 1], step=2e-5)


def test_segments_clear_sees_a_thin_wall() -> None:
    blocked = np.zeros((10, 10), dtype=bool)
    blocked[:, 5] = True
    assert not segments_clear(blocked, np.array([[2.5, 0.5]]), np.array([[2.5, 9.5]]))[0]
    assert segments_clear(blocked, np.array([[2.5, 0.5]]), np.array([[7.5, 4.5]]))[0]


def test_cut_and_resample_long_path() -> None:
    x = np.linspace(0, 40, 81)
    path = np.stack([x, np.zeros_like(x)], axis=1)
    out = cut_and_resample(path, 15.0, 16)
    assert out.shape == (16, 2)
    np.testing.assert_allclose(out[:, 0], 15.0 * np.arange(1, 17) / 16)
    assert arc_lengths(np.vstack([[0, 0], out]))[-1] == pytest.approx(15.0)


def test_cut_and_resample_short_path_ends_at_goal() -> None:
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    out = cut_and_resample(path, 15.0, 16)
    np.testing.assert_allclose(out[-1], [3.0, 4.0])
    steps = np.linalg.norm(np.diff(np.vstack([[0, 0], out]), axis=0), axis=1)
    # evenly spaced by arc length: chords are at most the arc step of 7/16
    assert steps.max() <= 7.0 / 16 + 1e-9 and steps.min() > 0


def test_batched_string_pull_equals_one_by_one() -> None:
    rng = np.random.default_rng(11)
    lethal = rng.random((60, 60)) < 0.12
    cost = np.where(lethal, np.inf, 0.0).astype(np.float32)
    free = np.argwhere(~lethal)
    paths = []
    for _ in range(12):
        s, g = free[rng.integers(len(free))], free[rng.integers(len(free))]
        p = astar(cost, lethal, (int(s[0]), int(s[1])), (int(g[0]), int(g[1])))
        if p is not None:
            paths.append(p)
    batched = string_pull_many(paths, lethal)
    for p, b in zip(paths, batched, strict=True):
        np.testing.assert_array_equal(string_pull(p, lethal), b)
