"""Goals for a group of anchors: the distance rule of DESIGN §4, stratified by bearing.

A group is a run of consecutive anchors of one split and one free-space component
(:mod:`pipeline.labelling.planner`). Each goal slot asks for one of the two
half-planes of the robot's base_link frame, *ahead* (x > 0) or *behind* (x <= 0): the
one that has fewer goals so far among the split's groups, and on a tie alternately
from a seeded coin flip per group. So about half of a split's goals lie ahead of the
robot whatever the drive looks like, and anchors that can only have goals on one side
(near the end of the mapped area) are made up for by the others. A goal of a slot must
lie in that slot's half-plane for every anchor of the group. When no acceptable goal
exists in the slot's half-plane, the slot falls back to the other one (counted as
``fallback``).

Within a half-plane, goals are drawn uniformly, without replacement, among the free
cells (grid free and not lethal) in the allowed annulus around the group's first
anchor, and re-drawn (up to ``max_goal_tries``) until one is reachable (same
4-connected passable component as the anchors: with corner cutting forbidden this is
exactly reachability under the 8-connected moves), within the distance rule and in
the half-plane for every anchor of the group, not in a test block for train anchors,
and not already used by the group. Rejections are counted by reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections import Counter

    from pipeline.labelling.planner import MapContext
    from pipeline.labelling.split import BlockSplit

AHEAD = "ahead"
BEHIND = "behind"
FALLBACK = "fallback"


def ahead_of(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(A, N) bool: whether each of (N, 2) odom points has x > 0 in each (A, 3) pose's frame."""
    p = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    x = c * (q[None, :, 0] - p[:, 0, None]) + s * (q[None, :, 1] - p[:, 1, None])
    return np.asarray(x > 0)


@dataclass
class GroupPool:
    """The candidate goal cells of one group, per half-plane of its first anchor.

    Attributes:
        ahead: indices into ``MapContext.free_cells`` in the annulus and ahead.
        behind: the same, behind.
    """

    ahead: np.ndarray
    behind: np.ndarray

    @classmethod
    def build(cls, ctx: MapContext, first: np.ndarray, rmin: float, rmax: float) -> GroupPool:
        dx = ctx.free_x - np.float32(first[0])
        dy = ctx.free_y - np.float32(first[1])
        d2 = dx * dx + dy * dy
        ring = np.flatnonzero((d2 >= np.float32(rmin * rmin)) & (d2 <= np.float32(rmax * rmax)))
        c, s = math.cos(float(first[2])), math.sin(float(first[2]))
        ahead = (np.float32(c) * dx[ring] + np.float32(s) * dy[ring]) > 0
        return cls(ahead=ring[ahead], behind=ring[~ahead])


def draw_slot_goal(
    ctx: MapContext,
    pose: np.ndarray,
    pool: GroupPool,
    want_ahead: bool,
    component: int,
    rmin: float,
    rmax: float,
    avoid_test: BlockSplit | None,
    used: set[tuple[int, int]],
    rng: np.random.Generator,
    max_tries: int,
    tries: Counter[str],
    bearing: Counter[str],
) -> tuple[tuple[int, int], bool] | None:
    """One goal cell for a slot of the group ``pose`` (G, 3): its half-plane, else the other.

    Returns:
        The goal cell and whether it lies ahead, or None when neither half-plane has one.
    """
    for ahead in (want_ahead, not want_ahead):
        cands = pool.ahead if ahead else pool.behind
        goal = _draw(
            ctx, pose, cands, ahead, component, rmin, rmax, avoid_test, used, rng, max_tries, tries
        )
        if goal is not None:
            bearing[AHEAD if ahead else BEHIND] += 1
            if ahead != want_ahead:
                bearing[FALLBACK] += 1
            return goal, ahead
    return None


def _draw(
    ctx: MapContext,
    pose: np.ndarray,
    pool: np.ndarray,
    ahead: bool,
    component: int,
    rmin: float,
    rmax: float,
    avoid_test: BlockSplit | None,
    used: set[tuple[int, int]],
    rng: np.random.Generator,
    max_tries: int,
    tries: Counter[str],
) -> tuple[int, int] | None:
    if len(pool) == 0:
        tries["no_free_cell_in_range"] += 1
        return None
    # draws without replacement, uniform over the free cells of the half-annulus
    picks = pool[rng.choice(len(pool), size=min(max_tries, len(pool)), replace=False)]
    cells = ctx.free_cells[picks]
    centres = ctx.free_xy[picks].astype(np.float64)
    reach = ctx.component[cells[:, 0], cells[:, 1]] == component
    d = np.linalg.norm(centres[:, None, :] - pose[None, :, :2], axis=-1)
    in_range = (d.min(axis=1) >= rmin) & (d.max(axis=1) <= rmax)
    side = ahead_of(pose, centres)
    same_side = np.asarray(side.all(axis=0) if ahead else ~side.any(axis=0), dtype=bool)
    n = len(picks)
    not_test = ~avoid_test.is_test(centres) if avoid_test is not None else np.ones(n, bool)
    fresh: np.ndarray = np.array([(int(p[0]), int(p[1])) not in used for p in cells], dtype=bool)
    checks = (
        ("unreachable", reach),
        ("out_of_range", in_range),
        ("bearing", same_side),
        ("in_test_block", not_test),
        ("duplicate", fresh),
    )
    good = reach & in_range & same_side & not_test & fresh
    hit = int(np.argmax(good)) if good.any() else n
    # count each rejected draw before the accepted one under its first failed check
    failed = np.zeros(hit, dtype=bool)
    for name, ok in checks:
        new_fail = ~ok[:hit] & ~failed
        failed |= new_fail
        if new_fail.any():
            tries[name] += int(new_fail.sum())
    if hit == n:
        tries["exhausted"] += 1
        return None
    tries["accepted"] += 1
    return (int(cells[hit, 0]), int(cells[hit, 1]))
