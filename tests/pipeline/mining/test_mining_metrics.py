"""Challenge metrics on hand-built maps and paths whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.errors import BagFormatError
from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from pipeline.mining.metrics import (
    ChallengeThresholds,
    clutter,
    expert_jerk,
    length_ratio,
    sample_metrics,
    to_map,
    width_m,
)

RES = 0.1
STRAIGHT = np.stack([np.arange(1, 17) * 0.9, np.zeros(16)], axis=1)  # 14.4 m ahead


def make_map(
    grid: np.ndarray, origin: tuple[float, float], inflation_m: float = 0.35
) -> OccupancyMap:
    """A map whose lethal mask is the occupied cells grown by ``inflation_m`` (a square)."""
    occupied = grid == OCCUPIED
    r = math.ceil(inflation_m / RES)
    lethal = occupied.copy()
    h, w = grid.shape
    ys, xs = np.nonzero(occupied)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            lethal[np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)] = True
    cost = np.where(lethal, np.inf, 0.0).astype(np.float32)
    return OccupancyMap(grid, lethal, cost, np.array(origin, dtype=np.float64), RES, inflation_m)


def corridor_map(width: float, along_y: bool = False) -> OccupancyMap:
    """A straight corridor of free span ``width`` centred on the line y = 0 (or x = 0)."""
    n_across, n_along = 200, 300  # 20 m across, 30 m along, the path runs along from -5 m
    grid = np.full((n_across, n_along), OCCUPIED, dtype=np.uint8)
    centres = -10.0 + (np.arange(n_across) + 0.5) * RES
    grid[np.abs(centres) < width / 2] = FREE
    if along_y:
        return make_map(np.ascontiguousarray(grid.T), (-10.0, -5.0))
    return make_map(grid, (-5.0, -10.0))


@pytest.mark.parametrize(("width", "flagged"), [(1.5, True), (4.0, False)])
def test_corridor_width_is_flagged_only_when_narrow(width: float, flagged: bool) -> None:
    occ = corridor_map(width)
    w = width_m(occ, np.array([0.0, 0.0, 0.0]), STRAIGHT)
    assert w is not None
    assert abs(w - width) <= RES  # within one cell of the true span
    th = ChallengeThresholds()
    assert th.flags({"width_m": w})["width_m"] is flagged


def test_width_uses_the_anchor_pose() -> None:
    # the same 1.5 m corridor along the map's y axis, robot at (0, 2) heading +y
    occ = corridor_map(1.5, along_y=True)
    w = width_m(occ, np.array([0.0, 2.0, math.pi / 2]), STRAIGHT)
    assert w is not None
    assert abs(w - 1.5) <= RES
    # heading along x instead, the path leaves the corridor into the wall: width 0
    assert width_m(occ, np.array([0.0, 2.0, 0.0]), STRAIGHT) == 0.0


def test_width_caps_each_side_and_treats_unknown_as_configured() -> None:
    grid = np.full((300, 300), FREE, dtype=np.uint8)
    occ = make_map(grid, (-15.0, -15.0))
    w = width_m(occ, np.zeros(3), STRAIGHT[:8], cap_m=10.0)
    assert w == pytest.approx(20.0)
    occ.grid[:] = UNKNOWN
    assert width_m(occ, np.zeros(3), STRAIGHT[:8]) == pytest.approx(20.0)
    assert width_m(occ, np.zeros(3), STRAIGHT[:8], unknown_blocks=True) == 0.0
    assert width_m(occ, np.zeros(3), np.full((16, 2), np.nan)) is None


def test_clutter_of_a_disc_30_percent_occupied() -> None:
    rng = np.random.default_rng(0)
    grid = np.full((100, 100), FREE, dtype=np.uint8)
    occ = make_map(grid, (-5.0, -5.0))
    iy, ix = np.mgrid[0:100, 0:100]
    centres = occ.cell_to_world(np.stack([iy, ix], axis=-1))
    disc = np.flatnonzero((np.linalg.norm(centres, axis=-1) <= 3.0).ravel())
    order = rng.permutation(disc)
    n_unknown = len(disc) // 5
    unknown, known = order[:n_unknown], order[n_unknown:]
    n_occ = round(0.3 * len(known))
    grid.ravel()[unknown] = UNKNOWN  # unknown cells must not count
    grid.ravel()[known[:n_occ]] = OCCUPIED
    outside = np.setdiff1d(np.arange(grid.size), disc)
    grid.ravel()[outside] = OCCUPIED  # cells beyond 3 m must not count either
    value = clutter(occ, np.array([0.0, 0.0, 1.0]))
    assert value == pytest.approx(0.30, abs=0.005)
    assert ChallengeThresholds().flags({"clutter": value})["clutter"]
    grid.ravel()[known[:n_occ]] = FREE
    grid.ravel()[known[: len(known) // 20]] = OCCUPIED
    low = clutter(occ, np.zeros(3))
    assert low == pytest.approx(0.05, abs=0.005)
    assert not ChallengeThresholds().flags({"clutter": low})["clutter"]
    grid[:] = UNKNOWN
    assert clutter(occ, np.zeros(3)) is None


def test_straight_constant_speed_expert_has_no_jerk() -> None:
    dt = np.arange(1, 17) * 0.9 / 1.2  # 1.2 m/s
    j = expert_jerk(STRAIGHT, dt)
    assert j is not None
    assert j == pytest.approx(0.0, abs=1e-6)


def test_zigzag_expert_is_flagged_on_jerk() -> None:
    zigzag = STRAIGHT.copy()
    zigzag[:, 1] = np.where(np.arange(16) % 2 == 0, 0.5, -0.5)
    dt = np.arange(1, 17) * 0.9
    j = expert_jerk(zigzag, dt)
    assert j is not None
    assert j > ChallengeThresholds().expert_jerk
    assert ChallengeThresholds().flags({"expert_jerk": j})["expert_jerk"]


def test_smooth_arc_has_its_true_jerk() -> None:
    # a 5 m-radius arc at 1 m/s: jerk v^3/r^2 = 0.04 m/s^3, far below the threshold
    s = np.arange(1, 17) * 0.9
    arc = np.stack([5.0 * np.sin(s / 5.0), 5.0 * (1 - np.cos(s / 5.0))], axis=1)
    assert expert_jerk(arc, s) == pytest.approx(0.04, abs=0.01)
    # linear resampling turns each waypoint into a velocity step and inflates it
    linear = expert_jerk(arc, s, interpolation="linear")
    assert linear is not None and linear > 1.0


def test_jerk_without_expert_or_too_short() -> None:
    assert expert_jerk(None, None) is None
    assert expert_jerk(STRAIGHT, None) is None
    assert expert_jerk(STRAIGHT[:2], np.array([0.1, 0.2])) is None  # under 4 samples at 10 Hz
    assert expert_jerk(STRAIGHT, np.full(16, np.nan)) is None


def _detour(apex_h: float, n: int = 16) -> np.ndarray:
    """Waypoints evenly spaced by arc length along (0,0) -> (5, h) -> (10, 0)."""
    corners = np.array([[0.0, 0.0], [5.0, apex_h], [10.0, 0.0]])
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    s = np.linspace(0, seg.sum(), n + 1)[1:]
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return np.stack([np.interp(s, cum, corners[:, k]) for k in range(2)], axis=1)


def test_detour_twice_the_astar_length_gives_ratio_two() -> None:
    grid = np.full((300, 300), FREE, dtype=np.uint8)
    occ = make_map(grid, (-10.0, -15.0))
    expert = _detour(math.sqrt(75.0))  # two 10 m legs between endpoints 10 m apart
    ratio = length_ratio(occ, np.array([0.0, 0.0, 0.0]), expert)
    assert ratio == pytest.approx(2.0, rel=0.01)
    assert ChallengeThresholds().flags({"length_ratio": ratio})["length_ratio"]
    # an expert on the straight line matches A*
    assert length_ratio(occ, np.zeros(3), STRAIGHT[:11] * (10 / 9.9)) == pytest.approx(
        1.0, rel=0.01
    )


def test_length_ratio_none_when_unreachable_or_no_expert() -> None:
    grid = np.full((300, 300), FREE, dtype=np.uint8)
    grid[140:160, 195:215] = OCCUPIED  # a block around the expert's end at (10, 0)
    occ = make_map(grid, (-10.0, -15.0))
    occ.lethal[130:170, 185:225] = True
    occ.lethal[145:155, 200:210] = False  # a free pocket enclosed by lethal cells
    occ.cost = np.where(occ.lethal, np.inf, 0.0).astype(np.float32)
    occ.grid[145:155, 200:210] = FREE
    assert length_ratio(occ, np.zeros(3), STRAIGHT[:11] * (10 / 9.9)) is None
    assert length_ratio(occ, np.zeros(3), None) is None
    assert length_ratio(occ, np.zeros(3), np.array([[100.0, 0.0]])) is None  # off the map


def test_length_ratio_around_a_wall() -> None:
    grid = np.full((600, 400), FREE, dtype=np.uint8)  # y from -15 m to 45 m
    grid[:, 150] = OCCUPIED  # a wall at x = 5 m across the whole map ...
    grid[205:215, 150] = FREE  # ... with a 1 m door 5.5 m to the left (y in [5.5, 6.5))
    occ = make_map(grid, (-10.0, -15.0), inflation_m=0.2)
    # an expert that goes straight through the wall is 1/x of the way around it
    straight = STRAIGHT[:11] * (10 / 9.9)
    ratio = length_ratio(occ, np.zeros(3), straight)
    detour = 2 * math.hypot(5.0, 6.0)  # A* bends through the door
    assert ratio == pytest.approx(10.0 / detour, rel=0.03)
    # a door 40 m away: A* would need eight times the expert's length; the bounded
    # search (paths up to twice the expert) reports no path rather than search the map
    occ.grid[205:215, 150] = OCCUPIED
    occ.lethal[:, 148:153] = True
    occ.lethal[550:560, 148:153] = False
    occ.cost = np.where(occ.lethal, np.inf, 0.0).astype(np.float32)
    assert length_ratio(occ, np.zeros(3), straight) is None


def test_sample_metrics_combines_the_criteria() -> None:
    occ = corridor_map(1.5)
    dt = np.arange(1, 17) * 0.9
    out = sample_metrics(occ, np.zeros(3), STRAIGHT, STRAIGHT, dt, ChallengeThresholds())
    assert set(out) == {"width_m", "clutter", "expert_jerk", "length_ratio", "challenge"}
    assert out["width_m"] == pytest.approx(1.5, abs=RES)
    assert out["expert_jerk"] == pytest.approx(0.0, abs=1e-6)
    assert out["length_ratio"] == pytest.approx(1.0, rel=0.01)
    assert out["challenge"] is True  # width alone fires
    # 8 m wide: the 3 m clutter disc sees no wall either
    wide = sample_metrics(
        corridor_map(8.0), np.zeros(3), STRAIGHT, None, None, ChallengeThresholds()
    )
    assert wide["clutter"] == 0.0
    assert wide["expert_jerk"] is None and wide["length_ratio"] is None
    assert wide["challenge"] is False


def test_per_anchor_metrics_give_the_same_sample_metrics() -> None:
    from pipeline.mining.metrics import anchor_metrics

    occ, th = corridor_map(1.5), ChallengeThresholds()
    dt = np.arange(1, 17) * 0.9
    shared = anchor_metrics(occ, np.zeros(3), STRAIGHT, th)
    assert set(shared) == {"clutter", "length_ratio"}
    assert shared["length_ratio"] == pytest.approx(1.0, rel=0.01)
    once = sample_metrics(occ, np.zeros(3), STRAIGHT, STRAIGHT, dt, th)
    reused = sample_metrics(occ, np.zeros(3), STRAIGHT, STRAIGHT, dt, th, per_anchor=shared)
    assert once == reused


def test_to_map_rotates_then_translates() -> None:
    out = to_map(np.array([1.0, 2.0, math.pi / 2]), np.array([[1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_allclose(out, [[1.0, 3.0], [0.0, 2.0]], atol=1e-12)


def test_thresholds_reject_bad_params() -> None:
    with pytest.raises(BagFormatError, match=r"challenge\.mode 'some' is not one of any, all"):
        ChallengeThresholds(mode="some")
    with pytest.raises(BagFormatError, match=r"challenge.jerk_hz must be > 0"):
        ChallengeThresholds(jerk_hz=0.0)
    with pytest.raises(BagFormatError, match=r"challenge.width_m must be a finite number"):
        ChallengeThresholds(width_m=float("nan"))
    with pytest.raises(BagFormatError, match=r"challenge\.jerk_interpolation 'quintic'"):
        ChallengeThresholds(jerk_interpolation="quintic")
    th = ChallengeThresholds(mode="all")
    assert th.is_challenge(
        {"width_m": 1.0, "clutter": 0.3, "expert_jerk": 9.0, "length_ratio": 2.0}
    )
    assert not th.is_challenge(
        {"width_m": 1.0, "clutter": 0.3, "expert_jerk": None, "length_ratio": 2.0}
    )
