"""Labels that stay clear of the sample's own cloud (DESIGN §6's ground-truth check).

The map pools every visit: where registration drifts between visits, evidence from
one visit can clear a cell that another sees occupied, so a label planned on the map
alone may pass through an obstacle that the sample's own LiDAR shows. PCR is scored
against exactly those points, and the ground truth must score PCR 0.

So every label is checked with the metric's test (:class:`Clearance`) against the
obstacle points of its own sample cloud; the labels of one anchor share its cloud and
are checked in one KD-tree query. A label that fails is planned again, from the same
anchor to the same goal, on the map with that cloud's obstacle cells added and
inflated like the map's (:func:`~pipeline.grids.occupancy.with_obstacles`; one
stamped map per anchor, shared by all of its failing labels; cloud cells the map
already has occupied change nothing and are skipped), then string-pulled, cut and
resampled as usual. If the new label still fails, or no path exists, the label is
dropped (``label_hits_own_cloud``).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from pipeline.geometry.obstacles import Clearance, densify, obstacle_mask, path_hits
from pipeline.grids.occupancy import with_obstacles
from pipeline.grids.occupancy_map import OCCUPIED
from pipeline.labelling.astar import path_length_m
from pipeline.labelling.clouds import CloudSpec, iter_sample_clouds
from pipeline.labelling.planner import (
    Labels,
    MapContext,
    enters_test_blocks,
    finish_labels,
    to_world,
)

if TYPE_CHECKING:
    from pipeline.io.extracted import ExtractFolder
    from pipeline.labelling.config import LabelConfig
    from pipeline.labelling.inputs import Poses
    from pipeline.labelling.split import BlockSplit


def anchor_obstacles(
    folder: ExtractFolder, poses: Poses, frames: np.ndarray, spec: CloudSpec
) -> list[np.ndarray]:
    """Per anchor the (K, 2) float32 local xy of its sample cloud's obstacle points."""
    out: list[np.ndarray] = [np.zeros((0, 2), np.float32)] * len(frames)
    for i, xyz, _ in iter_sample_clouds(folder, poses, frames, spec.crop_radius_m, spec.voxel_m):
        out[i] = np.ascontiguousarray(xyz[obstacle_mask(xyz, spec.clearance.band)][:, :2])
    return out


def hits(traj: np.ndarray, obstacles_xy: np.ndarray, check: Clearance) -> bool:
    """Whether one (H, 2) local label, origin prepended, fails the metric's collision test."""
    path = np.vstack([np.zeros((1, 2)), traj])
    return path_hits(path, obstacles_xy, check.collision_radius, check.densify_m)


def hits_many(trajs: np.ndarray, obstacles_xy: np.ndarray, check: Clearance) -> np.ndarray:
    """(L,) :func:`hits` of (L, H, 2) local labels against one cloud, one KD-tree query."""
    n = len(trajs)
    pts = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
    if n == 0 or len(pts) == 0:
        return np.zeros(n, dtype=bool)
    dense = [densify(np.vstack([np.zeros((1, 2)), t]), check.densify_m) for t in trajs]
    query = np.concatenate(dense)
    # only points within reach of the labels can be hit: the tree holds just those
    reach = float(np.sqrt((query**2).sum(axis=1).max())) + check.collision_radius
    pts = pts[(pts**2).sum(axis=1) <= reach * reach]
    if len(pts) == 0:
        return np.zeros(n, dtype=bool)
    d, _ = cKDTree(pts).query(query, k=1, distance_upper_bound=check.collision_radius)
    owner = np.repeat(np.arange(n), [len(x) for x in dense])
    bad = np.bincount(owner, weights=(d < check.collision_radius).astype(np.float64), minlength=n)
    return np.asarray(bad > 0)


def _stamped(
    ctx: MapContext,
    pose: np.ndarray,
    obstacles_xy: np.ndarray,
    cfg: LabelConfig,
    weight: float,
    decay: float,
) -> MapContext:
    """``ctx`` with one cloud's obstacle cells added (only the window they fall in is redone)."""
    occ = ctx.occ
    cells = occ.world_to_cell(to_world(pose, obstacles_xy.astype(np.float64)))
    cells = cells[occ.inside(cells)]
    # a cell the map already has occupied adds no lethal cell and no cost: its
    # inflation and clearance cost are in the map already
    cells = cells[occ.grid[cells[:, 0], cells[:, 1]] != OCCUPIED]
    if len(cells) == 0:
        return ctx
    # redo the cost where the new cells change it: within the inflation plus five decay
    # lengths (beyond that their clearance cost is under 1 % of its weight)
    pad = math.ceil((occ.inflation_m + 5 * decay) / occ.resolution) + 2
    h, w = occ.shape
    y0, x0 = (int(v) for v in np.maximum(cells.min(axis=0) - pad, 0))
    y1, x1 = int(min(cells[:, 0].max() + pad + 1, h)), int(min(cells[:, 1].max() + pad + 1, w))
    extra = np.zeros((y1 - y0, x1 - x0), dtype=bool)
    extra[cells[:, 0] - y0, cells[:, 1] - x0] = True
    win = (slice(y0, y1), slice(x0, x1))
    g, lethal_w, cost_w = with_obstacles(
        occ.grid[win], occ.lethal[win], occ.cost[win], extra, occ.resolution,
        occ.inflation_m, weight, decay,
    )  # fmt: skip
    grid, lethal, cost = occ.grid.copy(), occ.lethal.copy(), occ.cost.copy()
    grid[win], lethal[win], cost[win] = g, lethal_w, cost_w
    margin = round(cfg.pull_margin_m / occ.resolution)
    blocked = lethal_w | ~np.isfinite(cost_w)
    pull = ctx.pull_blocked.copy()
    pull[win] |= ndimage.binary_dilation(blocked, iterations=margin) if margin > 0 else blocked
    return dataclasses.replace(
        ctx,
        occ=dataclasses.replace(occ, grid=grid, lethal=lethal, cost=cost),
        pull_blocked=pull,
        search=ctx.search.patched((y0, y1, x0, x1), cost_w, lethal_w),
    )


def repair_labels(
    ctx: MapContext,
    labels: Labels,
    pose: np.ndarray,
    obstacles: list[np.ndarray],
    is_test: np.ndarray,
    split: BlockSplit | None,
    cfg: LabelConfig,
    check: Clearance,
    clearance_cost: tuple[float, float],
) -> tuple[Labels, Counter[str]]:
    """Check every label against its own cloud; re-plan or drop the ones that fail.

    Returns:
        The labels (re-planned ones replaced, dropped ones removed) and counts:
        ``checked``, ``replanned`` and ``label_hits_own_cloud`` (dropped).
    """
    counts: Counter[str] = Counter()
    n = len(labels.anchor)
    keep = np.ones(n, dtype=bool)
    traj = labels.traj.copy()
    length = labels.astar_length_m.copy()
    counts["checked"] += n
    if n == 0:
        return labels, counts
    order = np.argsort(labels.anchor, kind="stable")
    bounds = np.flatnonzero(np.diff(labels.anchor[order])) + 1
    res = ctx.occ.resolution
    for rows in np.split(order, bounds):
        a = int(labels.anchor[rows[0]])
        obst = obstacles[a]
        bad = rows[hits_many(traj[rows], obst, check)]
        if len(bad) == 0:
            continue
        local = _stamped(ctx, pose[a], obst, cfg, *clearance_cost)
        new = _replan(local, pose[a], labels.goal_xy[bad], cfg)
        ok = np.array([t is not None for t, _ in new], dtype=bool)
        if ok.any():
            trajs = np.stack([t for t, _ in new if t is not None])
            clear = ~hits_many(trajs, obst, check)
            if not is_test[a]:
                clear &= ~enters_test_blocks(
                    split, np.repeat(pose[a, None], len(trajs), 0), trajs, res
                )
            ok[np.flatnonzero(ok)] = clear
        for j, good, (t, cost_m) in zip(bad, ok, new, strict=True):
            if good and t is not None:
                traj[j], length[j] = t, cost_m
                counts["replanned"] += 1
            else:
                keep[j] = False
                counts["label_hits_own_cloud"] += 1
    out = dataclasses.replace(
        labels,
        anchor=labels.anchor[keep],
        goal_slot=labels.goal_slot[keep],
        goal_xy=labels.goal_xy[keep],
        traj=traj[keep],
        astar_length_m=length[keep],
    )
    return out, counts


def _replan(
    ctx: MapContext, pose: np.ndarray, goals_xy: np.ndarray, cfg: LabelConfig
) -> list[tuple[np.ndarray | None, float]]:
    """A* from the anchor to each of (M, 2) goals on ``ctx``'s map, finished like any label."""
    occ = ctx.occ
    starts, ok = _start(ctx, pose, cfg)
    out: list[tuple[np.ndarray | None, float]] = [(None, 0.0)] * len(goals_xy)
    if not ok:
        return out
    goals = occ.world_to_cell(np.asarray(goals_xy, dtype=np.float64).reshape(-1, 2))
    found: list[int] = []
    paths: list[np.ndarray] = []
    for i, g in enumerate(goals):
        got, _ = ctx.search.paths_to((int(g[0]), int(g[1])), starts[None, :])
        if got[0] is not None:
            found.append(i)
            paths.append(got[0])
    if not paths:
        return out
    finished = finish_labels(ctx, np.repeat(pose[None, :], len(paths), 0), paths, cfg)
    for i, cells, (traj, _) in zip(found, paths, finished, strict=True):
        if traj is not None:
            out[i] = (traj, path_length_m(cells, occ.resolution))
    return out


def _start(ctx: MapContext, pose: np.ndarray, cfg: LabelConfig) -> tuple[np.ndarray, bool]:
    """The anchor's start cell on a stamped map: its own cell, or the nearest passable
    one within ``snap_radius_m``."""
    occ = ctx.occ
    cell = occ.world_to_cell(pose[:2])
    if not bool(occ.inside(cell)):
        return cell, False
    r = math.ceil(cfg.snap_radius_m / occ.resolution)
    y0, x0 = max(int(cell[0]) - r, 0), max(int(cell[1]) - r, 0)
    win = (slice(y0, int(cell[0]) + r + 1), slice(x0, int(cell[1]) + r + 1))
    passable = ~occ.lethal[win] & np.isfinite(occ.cost[win])
    if passable[int(cell[0]) - y0, int(cell[1]) - x0]:
        return cell, True
    free = np.argwhere(passable)
    if len(free) == 0:
        return cell, False
    d = np.hypot(free[:, 0] + y0 - cell[0], free[:, 1] + x0 - cell[1])
    best = int(np.argmin(d))
    if d[best] * occ.resolution > cfg.snap_radius_m:
        return cell, False
    return np.array([free[best, 0] + y0, free[best, 1] + x0]), True
