"""Benchmark of the A* labeller at the paper protocol (not a timed test).

Builds a map of a simulated world (``--world sim``, the default: the simulator's
true obstacle layout of world 0 in the robot's height band, 100 m x 100 m at 0.1 m,
inflated and with the clearance cost of ``drift-data map``'s defaults; or
``--world boxes``: random boxes and walls on a ``--size-m`` square), drives a path
through it, and labels one anchor every ~0.33 m with ``goals_per_anchor`` train
goals (<= 60 m), twice in the same process:

- ``shared``: the labeller (:func:`pipeline.labelling.planner.plan_labels`): one
  compiled search per goal shared by ``anchors_per_search`` anchors;
- ``baseline``: the same (anchor, goal) pairs, one independent ``pyastar2d.astar_path``
  search per sample on the whole grid, no sharing, the same post-processing.

Prints one JSON object: labels/s of each, the speed-up, and peak memory
(tracemalloc peak of Python/numpy allocations per phase; ru_maxrss of the process).

Usage: ``python bench/label.py [--world sim|boxes] [--anchors 300] [--share 32]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
import tracemalloc

import numpy as np
from scipy import ndimage

from pipeline.grids.occupancy_map import FREE, OCCUPIED, OccupancyMap
from pipeline.labelling.astar import astar, path_length_m
from pipeline.labelling.config import LabelConfig
from pipeline.labelling.planner import MapContext, finish_label, plan_labels

RES = 0.1
INFLATION_M = 0.45
CLEARANCE_DECAY_M = 1.0


def make_map(size_m: float, seed: int) -> OccupancyMap:
    """Random boxes and wall segments on free ground, with an inflated cost grid."""
    rng = np.random.default_rng(seed)
    n = int(size_m / RES)
    occ = np.zeros((n, n), dtype=bool)
    area = size_m * size_m
    for _ in range(int(area / 60)):  # about one obstacle per 60 m² (trees, boxes)
        y, x = rng.integers(0, n, 2)
        h, w = rng.integers(3, 25, 2)
        occ[y : y + h, x : x + w] = True
    for _ in range(int(area / 1200)):  # walls
        y, x = rng.integers(0, n, 2)
        if rng.random() < 0.5:
            occ[y : y + 3, x : x + rng.integers(50, 300)] = True
        else:
            occ[y : y + rng.integers(50, 300), x : x + 3] = True
    dist = ndimage.distance_transform_edt(~occ) * RES
    lethal = dist <= INFLATION_M
    cost = np.where(lethal, np.inf, np.exp(-(dist - INFLATION_M) / CLEARANCE_DECAY_M)).astype(
        np.float32
    )
    grid = np.where(occ, OCCUPIED, FREE).astype(np.uint8)
    return OccupancyMap(grid, lethal, cost, np.zeros(2), RES, INFLATION_M)


def sim_map(index: int) -> OccupancyMap:
    """The simulator's true obstacle layout of world ``index``, inflated like ``drift-data map``."""
    from pipeline.grids.mapping import MapConfig
    from pipeline.grids.occupancy import inflate
    from pipeline.sim.config import SimConfig
    from pipeline.sim.world import generate_world

    mc = MapConfig()
    world = generate_world(SimConfig(), index)
    occupied = world.blocked(mc.obstacle_z_min_m, mc.obstacle_z_max_m)
    grid = np.where(occupied, OCCUPIED, FREE).astype(np.uint8)
    lethal, cost = inflate(
        grid, world.resolution, mc.inflation_m, mc.clearance_weight, mc.clearance_decay_m, False
    )
    return OccupancyMap(grid, lethal, cost, world.origin.copy(), world.resolution, mc.inflation_m)


def drive(occ: OccupancyMap, n_anchors: int, seed: int) -> np.ndarray:
    """(K, 3) anchor poses ~0.33 m apart along shortest paths between random waypoints."""
    rng = np.random.default_rng(seed)
    free = np.argwhere(~occ.lethal)
    poses: list[np.ndarray] = []
    cur = free[rng.integers(len(free))]
    while sum(len(p) for p in poses) < n_anchors:
        nxt = free[rng.integers(len(free))]
        if np.hypot(*(nxt - cur)) * RES > 40:
            continue
        path = astar(occ.cost, occ.lethal, tuple(cur), tuple(nxt))
        if path is None or len(path) < 10:
            continue
        xy = occ.cell_to_world(path)[::3]
        yaw = np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0]))
        poses.append(np.column_stack([xy, yaw]))
        cur = nxt
    return np.vstack(poses)[:n_anchors]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", choices=("sim", "boxes"), default="sim")
    ap.add_argument("--size-m", type=float, default=120.0, help="side of the boxes world")
    ap.add_argument("--anchors", type=int, default=300)
    ap.add_argument("--share", type=int, default=LabelConfig.anchors_per_search)
    ap.add_argument("--baseline-max", type=int, default=300, help="labels timed for the baseline")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import pyastar2d  # dev extra: the baseline only

    occ = sim_map(args.seed) if args.world == "sim" else make_map(args.size_m, args.seed)
    pose = drive(occ, args.anchors, args.seed + 1)
    cfg = LabelConfig(anchors_per_search=args.share)

    tracemalloc.start()
    t0 = time.perf_counter()
    ctx = MapContext.build(occ, cfg)
    t_build = time.perf_counter() - t0
    t1 = time.perf_counter()
    labels = plan_labels(ctx, pose, np.zeros(len(pose), bool), None, cfg, np.random.default_rng(0))
    t_label = time.perf_counter() - t1
    _, peak_shared = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    n = len(labels.anchor)

    # baseline: the same pairs, one pyastar2d search each on the full grid
    weights = np.where(occ.lethal, np.inf, 1.0 + occ.cost).astype(np.float32)
    m = min(n, args.baseline_max)
    tracemalloc.start()
    tb = time.perf_counter()
    ok = 0
    max_dev = 0.0
    for i in range(m):
        a = labels.anchor[i]
        s = ctx.start_cells(pose[a : a + 1, :2], cfg.snap_radius_m)[0][0]
        g = occ.world_to_cell(labels.goal_xy[i])
        cells = pyastar2d.astar_path(
            weights, (int(s[0]), int(s[1])), (int(g[0]), int(g[1])), allow_diagonal=True
        )
        if cells is None:
            continue
        traj, _ = finish_label(ctx, pose[a], np.asarray(cells, dtype=np.int64), cfg)
        if traj is not None:
            ok += 1
            max_dev = max(max_dev, abs(path_length_m(cells, RES) - labels.astar_length_m[i]))
    t_base = time.perf_counter() - tb
    _, peak_base = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    shared_rate = n / t_label
    base_rate = m / t_base
    dists = np.linalg.norm(labels.goal_xy - pose[labels.anchor, :2], axis=1)
    print(
        json.dumps(
            {
                "world": args.world,
                "map_cells": list(occ.shape),
                "load_average_1m": round(os.getloadavg()[0], 2),
                "cpus": os.cpu_count(),
                "resolution_m": RES,
                "anchors": len(pose),
                "labels": n,
                "goal_dist_m": {"mean": float(dists.mean()), "max": float(dists.max())},
                "anchors_per_search": args.share,
                "searches": labels.searches,
                "map_build_s": round(t_build, 3),
                "shared_labels_per_s": round(shared_rate, 1),
                "shared_labels_per_s_incl_build": round(n / (t_label + t_build), 1),
                "baseline_labels": m,
                "baseline_ok": ok,
                "baseline_labels_per_s": round(base_rate, 1),
                "speedup": round(shared_rate / base_rate, 2),
                "baseline_vs_shared_length_max_abs_diff_m": round(max_dev, 3),
                "peak_tracemalloc_mb": {
                    "shared": round(peak_shared / 2**20, 1),
                    "baseline": round(peak_base / 2**20, 1),
                },
                "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                "dropped": dict(labels.dropped),
                "goal_tries": dict(labels.goal_tries),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
