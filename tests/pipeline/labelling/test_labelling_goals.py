"""Goals: balanced bearings (ahead/behind the robot), fallbacks, and goal sharing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from pipeline.grids.occupancy_map import FREE, OCCUPIED, OccupancyMap
from pipeline.labelling.config import LabelConfig
from pipeline.labelling.goals import ahead_of
from pipeline.labelling.planner import Labels, MapContext, plan_labels, to_local

RES = 0.5


def lopsided_map(
    ahead_m: float = 57.0, behind_m: float = 105.0, half_width_m: float = 105.0
) -> OccupancyMap:
    """Open ground from x = -behind_m to x = ahead_m (|y| < half_width_m), scattered posts.

    Seen from the origin heading +x, the test annulus (50-100 m) has a thin strip ahead
    and a wide region behind: uniform draws would put few goals ahead.
    """
    rng = np.random.default_rng(1)
    w, h = int((ahead_m + behind_m) / RES), int(2 * half_width_m / RES)
    occ = np.zeros((h, w), dtype=bool)
    for _ in range(int(150 * half_width_m / 105.0)):
        y, x = rng.integers(0, h), rng.integers(0, w)
        occ[y : y + 3, x : x + 3] = True
    # keep the drive line itself clear
    iy = np.arange(h) * RES - half_width_m + RES / 2
    occ[np.abs(iy) < 3.0, :] = False
    dist = ndimage.distance_transform_edt(~occ) * RES
    lethal = dist <= 0.5
    cost = np.where(lethal, np.inf, np.exp(-(dist - 0.5))).astype(np.float32)
    grid = np.where(occ, OCCUPIED, FREE).astype(np.uint8)
    origin = np.array([-behind_m, -half_width_m])
    return OccupancyMap(grid, lethal, cost, origin, RES, 0.5)


def drive(n: int = 30, heading: float = 0.0) -> np.ndarray:
    """(n, 3) anchors 0.33 m apart along +x from the origin, all heading ``heading``."""
    x = np.arange(n) * 0.33 - 5.0
    return np.stack([x, np.zeros(n), np.full(n, heading)], axis=1)


def plan(occ: OccupancyMap, pose: np.ndarray, test: bool, **kw: int) -> Labels:
    cfg = LabelConfig(goals_per_anchor=5, search_landmarks=1, **kw)  # type: ignore[arg-type]
    ctx = MapContext.build(occ, cfg)
    is_test = np.full(len(pose), test)
    return plan_labels(ctx, pose, is_test, None, cfg, np.random.default_rng(0))


def ahead_share(labels: Labels, pose: np.ndarray) -> float:
    local = np.stack(
        [to_local(pose[a], g) for a, g in zip(labels.anchor, labels.goal_xy, strict=True)]
    )
    return float((local[:, 0] > 0).mean())


@pytest.mark.parametrize(("test", "ahead_m"), [(True, 55.0), (False, 12.0)])
def test_bearings_are_balanced_where_space_is_lopsided(test: bool, ahead_m: float) -> None:
    # a corridor 50 m wide reaching ahead_m ahead and 105 m behind: of the free cells in
    # the allowed annulus, uniform draws would put 13 % (test) or 17 % (train) ahead
    occ = lopsided_map(ahead_m=ahead_m, half_width_m=25.0 if not test else 30.0)
    pose = drive()
    labels = plan(occ, pose, test)
    assert len(labels.anchor) >= 0.9 * 5 * len(pose)
    share = ahead_share(labels, pose)
    assert 0.35 <= share <= 0.65, share
    assert labels.goal_bearing["fallback"] == 0
    assert labels.goal_bearing["ahead"] + labels.goal_bearing["behind"] == 5 * 10
    # a goal lies on the same side of every anchor that shares it
    for g in np.unique(labels.goal_xy, axis=0):
        rows = np.flatnonzero((labels.goal_xy == g).all(axis=1))
        side = ahead_of(pose[labels.anchor[rows]], g[None])[:, 0]
        assert side.all() or not side.any()
    dist = np.linalg.norm(labels.goal_xy - pose[labels.anchor, :2], axis=1)
    if test:
        assert (dist > 50.0).all() and (dist <= 100.0).all()
    else:
        assert (dist <= 60.0).all()


def test_no_room_ahead_falls_back_behind_and_counts_it() -> None:
    # the map ends 35 m ahead and 25 m aside: no test goal (> 50 m) can lie ahead
    occ = lopsided_map(ahead_m=35.0, half_width_m=25.0)
    pose = drive()
    labels = plan(occ, pose, True)
    assert len(labels.anchor) > 0
    assert ahead_share(labels, pose) == 0.0
    # the slots keep asking for the side that has fewer goals (ahead): all but the
    # first one or two fell back
    assert labels.goal_bearing["fallback"] >= 48
    assert labels.goal_bearing["behind"] == 50 and labels.goal_bearing["ahead"] == 0


@pytest.mark.parametrize(("share", "least"), [(1, 1.0), (3, 1 / 3), (4, 0.25)])
def test_distinct_goal_share(share: int, least: float) -> None:
    occ = lopsided_map()
    pose = drive()
    labels = plan(occ, pose, True, anchors_per_search=share)
    n = len(labels.anchor)
    distinct = len({(float(x), float(y)) for x, y in labels.goal_xy})
    assert n > 0 and distinct / n >= least - 1e-9
    # a goal is shared by at most anchors_per_search samples
    _, counts = np.unique(labels.goal_xy, axis=0, return_counts=True)
    assert counts.max() <= share


def test_search_threads_give_the_same_labels() -> None:
    """plan_labels with 3 search threads: the same goals, labels and counts as with one."""
    occ = lopsided_map()
    pose = drive(n=24)
    is_test = np.zeros(len(pose), bool)
    is_test[12:] = True  # both distance rules, two groups' worth of pending searches each
    out = []
    for threads in (1, 3):
        cfg = LabelConfig(goals_per_anchor=4, search_landmarks=1)
        ctx = MapContext.build(occ, cfg)
        rng = np.random.default_rng(5)
        out.append(plan_labels(ctx, pose, is_test, None, cfg, rng, threads=threads))
    one, three = out
    assert len(one.anchor) >= 0.9 * 4 * len(pose)
    np.testing.assert_array_equal(one.anchor, three.anchor)
    np.testing.assert_array_equal(one.goal_slot, three.goal_slot)
    np.testing.assert_array_equal(one.goal_xy, three.goal_xy)
    np.testing.assert_array_equal(one.traj, three.traj)
    np.testing.assert_array_equal(one.astar_length_m, three.astar_length_m)
    assert one.searches == three.searches > 0
    assert one.dropped == three.dropped and one.goal_tries == three.goal_tries
