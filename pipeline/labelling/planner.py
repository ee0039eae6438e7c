"""Goals and A* labels for a set of anchors on one occupancy map (DESIGN §4).

Sharing. Consecutive anchors of the same split and the same free-space component
are grouped ``anchors_per_search`` at a time. Each group draws ``goals_per_anchor``
goals that satisfy the distance rule for every anchor of the group, stratified by
bearing (:mod:`pipeline.labelling.goals`), and one A* search from each goal gives the
optimal path from every anchor of the group to it (:meth:`GridSearch.paths_to`). So
each goal is shared by ``anchors_per_search`` samples; with ``anchors_per_search: 1``
each anchor draws its own goals, the paper's protocol taken literally, at the cost of
one search per label.

A label: the cell path, string-pulled with ``pull_margin_m`` of extra clearance,
starting at the anchor's exact position, moved to the anchor frame, cut at
``max_arc_m`` and resampled to ``horizon`` waypoints. The polyline origin → w_1 → …
→ w_H is checked against the lethal grid every quarter cell; if the pulled path's
chords fail, the un-pulled cell path is tried, and failing that the label is
dropped (``label_collides``). A train label that enters a test block is dropped
(``train_label_in_test_block``). A group's labels of all its goals are finished and
checked in one batch.
"""

from __future__ import annotations

import math
from collections import Counter
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from pipeline.geometry.obstacles import densify
from pipeline.grids.occupancy_map import FREE
from pipeline.labelling.astar import (
    GridSearch,
    arc_lengths,
    cut_and_resample,
    path_length_m,
    polylines_clear,
    string_pull_many,
)
from pipeline.labelling.goals import GroupPool, draw_slot_goal

if TYPE_CHECKING:
    from collections.abc import Iterator

    from pipeline.grids.occupancy_map import OccupancyMap
    from pipeline.labelling.config import LabelConfig
    from pipeline.labelling.split import BlockSplit

# string-pull only this multiple of max_arc_m of the raw path first (the pulled arc is
# shorter than the raw one; the whole path is pulled when the prefix falls short)
_PULL_PREFIX = 1.3


def to_local(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(…, 2) odom points into the local frame of ``pose`` = (x, y, yaw)."""
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    d = np.asarray(xy, dtype=np.float64) - np.asarray(pose[:2], dtype=np.float64)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(…, 2) local points of ``pose`` into odom."""
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    p = np.asarray(xy, dtype=np.float64)
    return np.stack(
        [pose[0] + c * p[..., 0] - s * p[..., 1], pose[1] + s * p[..., 0] + c * p[..., 1]], axis=-1
    )


@dataclass
class Labels:
    """Planned labels (L of them) for a set of anchors.

    Attributes:
        anchor: (L,) index of the anchor.
        goal_slot: (L,) which of the anchor's goals (0..goals_per_anchor-1).
        goal_xy: (L, 2) goal in odom.
        traj: (L, H, 2) waypoints in the anchor's local frame.
        astar_length_m: (L,) length of the full cell path to the goal.
        goal_tries: rejection counts while drawing goals.
        dropped: labels dropped by reason.
        searches: number of graph searches.
        goal_bearing: goals drawn ahead of / behind the robot, and slots that fell
            back to the other half-plane (:mod:`pipeline.labelling.goals`).
    """

    anchor: np.ndarray
    goal_slot: np.ndarray
    goal_xy: np.ndarray
    traj: np.ndarray
    astar_length_m: np.ndarray
    goal_tries: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    searches: int = 0
    goal_bearing: Counter[str] = field(default_factory=Counter)


@dataclass
class MapContext:
    """Everything about one map that labelling reuses across anchors."""

    occ: OccupancyMap
    passable: np.ndarray
    component: np.ndarray
    pull_blocked: np.ndarray
    snap_index: np.ndarray
    snap_dist_m: np.ndarray
    free_cells: np.ndarray
    free_xy: np.ndarray
    free_x: np.ndarray
    free_y: np.ndarray
    search: GridSearch

    @classmethod
    def build(cls, occ: OccupancyMap, cfg: LabelConfig) -> MapContext:
        passable = ~occ.lethal.astype(bool) & np.isfinite(occ.cost)
        component, _ = ndimage.label(passable)  # 4-connected: see the module docstring
        margin = round(cfg.pull_margin_m / occ.resolution)
        pull_blocked = (
            ndimage.binary_dilation(~passable, iterations=margin) if margin > 0 else ~passable
        )
        dist, index = ndimage.distance_transform_edt(~passable, return_indices=True)
        # goal candidates: known free cells outside the inflation
        free_cells = np.argwhere((occ.grid == FREE) & passable)
        free_xy = occ.cell_to_world(free_cells).astype(np.float32)
        return cls(
            occ=occ,
            passable=passable,
            component=component,
            pull_blocked=pull_blocked,
            snap_index=np.asarray(index),
            snap_dist_m=np.asarray(dist) * occ.resolution,
            free_cells=free_cells,
            free_xy=free_xy,
            free_x=np.ascontiguousarray(free_xy[:, 0]),
            free_y=np.ascontiguousarray(free_xy[:, 1]),
            search=GridSearch(occ.cost, occ.lethal),
        )

    def start_cells(self, xy: np.ndarray, snap_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) start cells of (K, 2) points (snapped off lethal cells) and (K,) ok flags."""
        cells = self.occ.world_to_cell(xy)
        inside = self.occ.inside(cells)
        c = np.where(inside[:, None], cells, 0)
        near = self.snap_dist_m[c[:, 0], c[:, 1]] <= snap_radius_m
        snapped = self.snap_index[:, c[:, 0], c[:, 1]].T
        ok = inside & near & self.passable[snapped[:, 0], snapped[:, 1]]
        return np.where(ok[:, None], snapped, -1), ok


def finish_label(
    ctx: MapContext, pose: np.ndarray, cells: np.ndarray, cfg: LabelConfig
) -> tuple[np.ndarray | None, str]:
    """String-pull, cut and resample one cell path; None with the reason when it fails."""
    return finish_labels(ctx, pose[None, :], [cells], cfg)[0]


def finish_labels(
    ctx: MapContext, poses: np.ndarray, paths: list[np.ndarray], cfg: LabelConfig
) -> list[tuple[np.ndarray | None, str]]:
    """:func:`finish_label` for many (pose, cell path) pairs, batching the grid checks."""
    occ = ctx.occ
    res = occ.resolution
    n = len(paths)
    prefixes: list[np.ndarray] = []
    for cells in paths:
        steps = np.linalg.norm(np.diff(cells, axis=0), axis=1) if len(cells) > 1 else np.zeros(0)
        cum = np.concatenate([[0.0], np.cumsum(steps)]) * res
        prefixes.append(cells[: int(np.searchsorted(cum, _PULL_PREFIX * cfg.max_arc_m)) + 1])
    pulled = string_pull_many(prefixes, ctx.pull_blocked)
    short = [
        i
        for i in range(n)
        if len(prefixes[i]) < len(paths[i])
        and arc_lengths(occ.cell_to_world(pulled[i]))[-1] < cfg.max_arc_m
    ]
    if short:
        for i, p in zip(
            short, string_pull_many([paths[i] for i in short], ctx.pull_blocked), strict=True
        ):
            pulled[i] = p
    start = occ.world_to_cell(poses[:, :2])
    inside = occ.inside(start)
    sc = np.where(inside[:, None], start, 0)
    start_in_lethal = ~inside | occ.lethal[sc[:, 0], sc[:, 1]]
    out: list[tuple[np.ndarray | None, str]] = [(None, "label_collides")] * n
    todo = list(range(n))
    for attempt in (pulled, paths):  # the pulled path, then the raw cell path
        trajs: list[np.ndarray] = []
        lines: list[np.ndarray] = []
        for i in todo:
            world = occ.cell_to_world(attempt[i])
            world[0] = poses[i, :2]
            if len(world) == 1:
                world = np.vstack([world, occ.cell_to_world(attempt[i][-1:])])
            traj = cut_and_resample(to_local(poses[i], world), cfg.max_arc_m, cfg.horizon)
            line = to_world(poses[i], traj)
            # a snapped anchor starts inside the inflation: check from its first waypoint
            trajs.append(traj)
            lines.append(line if start_in_lethal[i] else np.vstack([poses[i, None, :2], line]))
        ok = polylines_clear(occ.lethal, occ.origin, res, lines)
        for i, traj, good in zip(todo, trajs, ok, strict=True):
            if good:
                out[i] = (traj, "")
        todo = [i for i, good in zip(todo, ok, strict=True) if not good]
        if not todo:
            break
    return out


def _group(order: np.ndarray, keys: np.ndarray, size: int) -> list[np.ndarray]:
    """Split ``order`` into runs of equal ``keys`` of at most ``size`` elements."""
    groups: list[np.ndarray] = []
    if len(order) == 0:
        return groups
    k = keys[order]
    breaks = np.flatnonzero(k[1:] != k[:-1]) + 1
    for run in np.split(order, breaks):
        groups.extend(run[i : i + size] for i in range(0, len(run), size))
    return groups


def plan_labels(
    ctx: MapContext,
    pose: np.ndarray,
    is_test: np.ndarray,
    split: BlockSplit | None,
    cfg: LabelConfig,
    rng: np.random.Generator,
    *,
    threads: int = 1,
) -> Labels:
    """Goals and labels for (K, 3) anchor poses; ``is_test`` (K,) marks test anchors.

    ``split`` (when given) keeps train goals and train labels out of its test blocks.
    ``threads`` > 1 runs the A* searches in that many threads (the same labels).
    """
    occ = ctx.occ
    starts, ok = ctx.start_cells(pose[:, :2], cfg.snap_radius_m)
    comp = np.where(
        ok, ctx.component[np.clip(starts[:, 0], 0, None), np.clip(starts[:, 1], 0, None)], 0
    )
    dropped: Counter[str] = Counter()
    if (~ok).any():
        dropped["anchor_in_obstacle"] += int((~ok).sum()) * cfg.goals_per_anchor
    tries: Counter[str] = Counter()
    bearing: Counter[str] = Counter()
    out = _Out()
    order = np.flatnonzero(ok)
    if len(order) and cfg.search_landmarks > 0 and ctx.search.landmarks.shape[1] == 0:
        # landmarks spread along the drive: the searches end at anchors, and a landmark
        # near the target gives the tightest bounds
        pick = np.unique(np.linspace(0, len(order) - 1, cfg.search_landmarks).astype(np.int64))
        ctx.search.add_landmarks(starts[order[pick]], cfg.search_landmarks)
    searches0 = ctx.search.searches
    # group key: split and component, so a group shares one distance rule and one region
    key = comp * 2 + is_test.astype(np.int64)
    # goals ahead / behind so far, per split (the slots ask for the side that has fewer)
    sides = {True: [0, 0], False: [0, 0]}
    # first every group's goals (in order: the draws depend only on the rng and the
    # goals drawn before), each goal's search handed to the pool as it is drawn; then
    # the groups' labels in order as their searches end. The searches are the same
    # with any number of threads, so the labels are too.
    pending: list[tuple[np.ndarray, list[tuple[int, np.ndarray, Future[_Paths]]]]] = []
    with _search_pool(threads) as pool:
        for grp in _group(order, key, cfg.anchors_per_search):
            test = bool(is_test[grp[0]])
            rmin, rmax = (
                (cfg.test_goal_min_m, cfg.test_goal_max_m)
                if test
                else (cfg.train_goal_min_m, cfg.train_goal_max_m)
            )
            gpose = pose[grp]
            pool_cells = GroupPool.build(ctx, gpose[0], rmin, rmax)
            used: set[tuple[int, int]] = set()
            first_ahead = bool(rng.integers(2))
            side = sides[test]
            searches: list[tuple[int, np.ndarray, Future[_Paths]]] = []
            for slot in range(cfg.goals_per_anchor):
                want = side[0] < side[1] if side[0] != side[1] else first_ahead == (slot % 2 == 0)
                drawn = draw_slot_goal(
                    ctx,
                    gpose,
                    pool_cells,
                    want,
                    int(comp[grp[0]]),
                    rmin,
                    rmax,
                    None if test else split,
                    used,
                    rng,
                    cfg.max_goal_tries,
                    tries,
                    bearing,
                )
                if drawn is None:
                    dropped["no_goal"] += len(grp)
                    continue
                goal, ahead = drawn
                side[0 if ahead else 1] += 1
                used.add(goal)
                gxy = occ.cell_to_world(np.array(goal))
                searches.append((slot, gxy, _submit(pool, ctx.search, goal, starts[grp])))
            pending.append((grp, searches))
        for grp, searches in pending:
            _finish_group(ctx, pose, is_test, split, cfg, grp, searches, dropped, out)
    h = cfg.horizon
    return Labels(
        anchor=np.asarray(out.anchor, dtype=np.int64),
        goal_slot=np.asarray(out.slot, dtype=np.int64),
        goal_xy=np.asarray(out.goal, dtype=np.float64).reshape(-1, 2),
        traj=np.asarray(out.traj, dtype=np.float64).reshape(-1, h, 2),
        astar_length_m=np.asarray(out.length, dtype=np.float64),
        goal_tries=tries,
        dropped=dropped,
        searches=ctx.search.searches - searches0,
        goal_bearing=bearing,
    )


_Paths = tuple[list[np.ndarray | None], np.ndarray]


@dataclass
class _Out:
    """The labels planned so far, in order."""

    anchor: list[int] = field(default_factory=list)
    slot: list[int] = field(default_factory=list)
    goal: list[np.ndarray] = field(default_factory=list)
    traj: list[np.ndarray] = field(default_factory=list)
    length: list[float] = field(default_factory=list)


@contextmanager
def _search_pool(threads: int) -> Iterator[ThreadPoolExecutor | None]:
    """A pool of ``threads`` search threads, or None: search in the caller's thread."""
    if threads <= 1:
        yield None
        return
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="astar") as pool:
        yield pool


def _submit(
    pool: ThreadPoolExecutor | None, search: GridSearch, goal: tuple[int, int], starts: np.ndarray
) -> Future[_Paths]:
    if pool is not None:
        return pool.submit(search.paths_to, goal, starts)
    done: Future[_Paths] = Future()
    done.set_result(search.paths_to(goal, starts))
    return done


def _finish_group(
    ctx: MapContext,
    pose: np.ndarray,
    is_test: np.ndarray,
    split: BlockSplit | None,
    cfg: LabelConfig,
    grp: np.ndarray,
    searches: list[tuple[int, np.ndarray, Future[_Paths]]],
    dropped: Counter[str],
    out: _Out,
) -> None:
    """One group's labels from its goals' searches: finished, checked, appended to ``out``."""
    occ = ctx.occ
    b_anchor: list[int] = []
    b_slot: list[int] = []
    b_goal: list[np.ndarray] = []
    b_cells: list[np.ndarray] = []
    for slot, gxy, future in searches:
        paths, _ = future.result()
        for a_idx, cells in zip(grp, paths, strict=True):
            if cells is None:
                dropped["unreachable"] += 1
                continue
            b_anchor.append(int(a_idx))
            b_slot.append(slot)
            b_goal.append(gxy)
            b_cells.append(cells)
    if not b_anchor:
        return
    anchors = np.asarray(b_anchor)
    finished = finish_labels(ctx, pose[anchors], b_cells, cfg)
    good: list[int] = []
    trajs: list[np.ndarray] = []
    for i, (traj, why) in enumerate(finished):
        if traj is None:
            dropped[why] += 1
        else:
            good.append(i)
            trajs.append(traj)
    if not bool(is_test[grp[0]]) and good:
        inside = enters_test_blocks(split, pose[anchors[good]], np.asarray(trajs), occ.resolution)
        dropped["train_label_in_test_block"] += int(inside.sum())
        good = [i for i, bad in zip(good, inside, strict=True) if not bad]
        trajs = [t for t, bad in zip(trajs, inside, strict=True) if not bad]
    for i, traj in zip(good, trajs, strict=True):
        out.anchor.append(b_anchor[i])
        out.slot.append(b_slot[i])
        out.goal.append(b_goal[i])
        out.traj.append(traj)
        out.length.append(path_length_m(b_cells[i], occ.resolution))


def enters_test_blocks(
    split: BlockSplit | None, poses: np.ndarray, trajs: np.ndarray, step: float
) -> np.ndarray:
    """(L,) bool: :func:`enters_test_block` of (L, 3) poses and (L, H, 2) labels at once."""
    n = len(trajs)
    if split is None or n == 0 or not split.test_blocks:
        return np.zeros(n, dtype=bool)
    dense = [
        to_world(p, densify(np.vstack([np.zeros((1, 2)), t]), step))
        for p, t in zip(poses, trajs, strict=True)
    ]
    hit = split.is_test(np.concatenate(dense))
    owner = np.repeat(np.arange(n), [len(d) for d in dense])
    return np.asarray(np.bincount(owner, weights=hit.astype(np.float64), minlength=n) > 0)


def enters_test_block(
    split: BlockSplit | None, pose: np.ndarray, traj: np.ndarray, step: float
) -> bool:
    """Whether the local label origin → waypoints, sampled every ``step``, enters a test block."""
    if split is None:
        return False
    dense = densify(np.vstack([np.zeros((1, 2)), traj]), step)
    return bool(split.is_test(to_world(pose, dense)).any())
