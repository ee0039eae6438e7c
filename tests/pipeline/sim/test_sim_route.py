"""The simulated worlds differ from each other, and the drives wander through them."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.config import SimConfig
from pipeline.sim.robot import Drive, drive
from pipeline.sim.route import Clearance, Route, plan_route
from pipeline.sim.world import CHALLENGE_CLASSES, FEATURE_CLASSES, World, generate_world

CFG = SimConfig(duration_s=150.0)
ROUTE_M = CFG.duration_s * CFG.max_speed_mps + 30.0  # what simulate plans


@pytest.fixture(scope="module")
def worlds() -> list[World]:
    return [generate_world(CFG, i) for i in range(4)]


@pytest.fixture(scope="module")
def drives(worlds: list[World]) -> list[tuple[Route, Drive]]:
    out = []
    for i, world in enumerate(worlds[:2]):
        cl = Clearance(world, CFG)
        route = plan_route(world, CFG, ROUTE_M, np.random.default_rng([CFG.seed, i, 1]), cl)
        out.append((route, drive(world, route, cl, CFG, np.random.default_rng([CFG.seed, i, 2]))))
    return out


def _grid(world: World) -> dict[tuple[int, int], str]:
    return dict(zip(world.tile_cells, world.tiles, strict=True))


def _cells(x: np.ndarray, y: np.ndarray, size: float = 1.0) -> int:
    ij = np.floor(np.stack([x, y], axis=1) / size).astype(np.int64)
    return len(np.unique(ij, axis=0))


def test_worlds_of_one_seed_have_their_own_layouts(worlds: list[World]) -> None:
    grids = [_grid(w) for w in worlds]
    for a in range(len(worlds)):
        for b in range(a + 1, len(worlds)):
            assert worlds[a].tiles != worlds[b].tiles
            # most tiles hold another class in the other world, not just a shuffled tail
            same = sum(grids[a][c] == grids[b][c] for c in grids[a])
            assert same < 0.6 * len(grids[a]), (a, b, same)
    # the building (the first of each world) is not in the same place in every world
    homes = {next(c for c, k in g.items() if k == "building") for g in grids}
    assert len(homes) > 1
    # nor does the drive always start in the same tile, or pass the first gates the same way
    assert len({w.tile_cells[0] for w in worlds}) > 1
    assert len({tuple(np.round(w.gates[0][-1], 1)) for w in worlds}) > 1


def test_every_world_has_every_class_and_its_challenges_near_the_start(
    worlds: list[World],
) -> None:
    for w in worlds:
        assert set(FEATURE_CLASSES) <= set(w.tiles)
        assert w.tiles[0] == "open"
        start = np.asarray(w.tile_cells[0])
        for kind in CHALLENGE_CLASSES:
            ring = min(
                int(np.max(np.abs(np.asarray(c) - start)))
                for c, k in zip(w.tile_cells, w.tiles, strict=True)
                if k == kind
            )
            assert ring <= 2, (kind, ring)
    # densities and terrain are the world's own too
    counts = [w.counts.get("trees", 0) for w in worlds]
    assert len(set(counts)) > 1
    reliefs = [float(np.ptp(w.ground)) for w in worlds]
    assert max(reliefs) - min(reliefs) > 0.02


def test_route_wanders_revisits_places_and_passes_them_both_ways(worlds: list[World]) -> None:
    world = worlds[0]
    route = plan_route(world, CFG, 400.0, np.random.default_rng(5))
    assert len(set(route.visits)) < len(route.visits)  # some tile is passed again
    xy = route.xy
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    d = np.gradient(xy, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    # every 2 m cell: the passes through it at least 30 m of route apart, and their headings
    cell = np.floor(xy / 2.0).astype(int)
    key = cell[:, 0] * 1000 + cell[:, 1]
    revisited = opposite = 0
    for k in np.unique(key):
        idx = np.flatnonzero(key == k)
        if arc[idx[-1]] - arc[idx[0]] < 30.0:
            continue
        revisited += 1
        h0, later = heading[idx[0]], idx[arc[idx] - arc[idx[0]] >= 30.0]
        turn = np.abs((heading[later] - h0 + np.pi) % (2 * np.pi) - np.pi)
        opposite += bool(np.any(turn > 0.75 * np.pi))
    assert revisited >= 15
    assert opposite >= 10
    # it is a wander, not a line: it spreads over the world in both axes
    assert np.ptp(xy[:, 0]) > 30.0 and np.ptp(xy[:, 1]) > 30.0


def test_speeds_span_the_range_with_stops(drives: list[tuple[Route, Drive]]) -> None:
    assert CFG.max_speed_mps >= 1.2
    dt = 1.0 / CFG.odom_hz
    for route, d in drives:
        assert route.speed is not None
        assert float(route.speed.min()) < 0.45 and float(route.speed.max()) > 1.05
        # the drive itself goes slow for a while and fast for a while
        moving = d.v[d.v > 0.05]
        assert float(np.percentile(moving, 10)) < 0.55
        assert float(np.percentile(moving, 90)) > 0.95
        assert float(moving.max()) > 1.05
        assert float(d.v.max()) <= CFG.max_speed_mps + 1e-9
        # at least one stop of a second or more, mid-drive
        still = np.concatenate([[False], d.v[1:-1] < 1e-3, [False]])
        edges = np.flatnonzero(np.diff(still.astype(np.int8)))
        runs = (edges[1::2] - edges[0::2]) * dt
        assert runs.size and float(runs.max()) >= 1.0
        assert any(kind == "stop" for kind, _ in route.events)


def test_drive_covers_more_places_per_second_than_a_back_and_forth(
    drives: list[tuple[Route, Drive]],
) -> None:
    for _route, d in drives:
        driven = float(np.sum(np.hypot(np.diff(d.x), np.diff(d.y))))
        cells = _cells(d.x, d.y)
        # a straight back-and-forth over one tile row at the same speeds
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(d.x), np.diff(d.y)))])
        line = CFG.tile_m - np.abs(s % (2 * CFG.tile_m) - CFG.tile_m)
        shuttle = _cells(line + 0.5, np.full_like(line, 0.5))
        assert cells > 3 * shuttle
        assert cells / CFG.duration_s > 0.6
        # little of the drive retraces its own cells
        assert cells > 0.9 * driven
        assert np.ptp(d.x) > 20.0 and np.ptp(d.y) > 20.0
