"""Benchmark of the A* labeller (not a timed test).

Two workloads:

- ``--root DIR`` (the default when ``DIR/extract`` exists; ``.`` is the DAG's own
  outputs): the DAG's workload on one real bag: its extract, registered poses and
  occupancy map, the ``label``/``split`` sections of ``--params`` (the default goals per
  anchor, sharing and distance rule), and the own-cloud check on (every label checked
  against the obstacle points of its own sample cloud, re-planned or dropped);
- ``--world sim|boxes``: a synthetic map (the simulator's true obstacle layout of world
  0 in the robot's height band, or random boxes and walls on a ``--size-m`` square),
  inflated like ``drift-data map``, a drive through it with one anchor every ~0.33 m,
  train goals only, no clouds (so no own-cloud check).

Each is labelled in the same process by:

- ``ours``: the labeller (:func:`pipeline.labelling.planner.plan_labels` then
  :func:`pipeline.labelling.repair.repair_labels`): one A* search per goal shared by
  ``anchors_per_search`` anchors, each anchor's labels checked in one KD-tree query;
  with ``--threads`` search threads (default: this process's CPUs, as the stage runs
  locally), and again with one, which must give the same labels;
- ``baseline``: the same (anchor, goal) pairs (ours' planned labels), one independent
  ``pyastar2d.astar_path`` search per label on the whole grid, the same
  post-processing, the same own-cloud check per label (a re-plan is another pyastar2d
  search on the stamped map), the same test-block rule.

The baseline gets the same per-cell cost (``1 + cost``) and the same lethal set
(``inf``), but pyastar2d's move model is not ours: a diagonal step costs the entered
cell's weight (not sqrt(2) times the two cells' mean) and may cut a corner between two
lethal cells. The two searches therefore return different paths; the bench reports the
difference as distributions (median / p95 / max) of the absolute path-length
difference, and of the baseline path's excess cost under our move model over our
optimum (how far from optimal the baseline's path is for the problem ours solves),
with the baseline's corner cuts counted.

With ``--root``, the whole stage's work for the bag is timed too
(:func:`pipeline.labelling.labeller.label_bag` into a temporary folder: its clouds, which
the ``ours`` timings leave out because both labellers share them, overlapped with the
searches, then the plot and the Parquet write): ``stage_labels_per_s``.

Prints one JSON object and writes it to ``--out`` (default ``bench/out/label.json``):
labels/s of each, the ratios (ours with N threads and with one, each against the
one-thread baseline), the distributions, where our time goes, and peak memory
(ru_maxrss of the process; tracemalloc peaks per phase with ``--trace-memory``, which
slows the timed code).

Usage: ``python bench/label.py [--root DIR | --world sim|boxes] [--threads N]
[--baseline-max 300] [--out FILE]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
import tracemalloc
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from pipeline.executor import available_cpus
from pipeline.grids.occupancy_map import FREE, OCCUPIED, OccupancyMap
from pipeline.labelling import astar as astar_mod
from pipeline.labelling.astar import SQRT2, astar, path_length_m
from pipeline.labelling.config import LabelConfig, SplitConfig
from pipeline.labelling.planner import (
    Labels,
    MapContext,
    enters_test_block,
    finish_label,
    plan_labels,
    to_local,
)

OUT = Path(__file__).resolve().parent / "out"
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


def model_cost(cost: np.ndarray, lethal: np.ndarray, path: np.ndarray) -> tuple[float, int]:
    """Our move model's cost of a cell path (cells), and its corner cuts (moves ours forbids)."""
    p = np.asarray(path, dtype=np.int64)
    if len(p) < 2:
        return 0.0, 0
    step = np.diff(p, axis=0)
    diag = (step[:, 0] != 0) & (step[:, 1] != 0)
    c = cost[p[:, 0], p[:, 1]].astype(np.float64)
    total = float(np.sum(np.where(diag, SQRT2, 1.0) * (1.0 + 0.5 * (c[:-1] + c[1:]))))
    a, b = p[:-1][diag], p[1:][diag]
    cuts = int((lethal[a[:, 0], b[:, 1]] | lethal[b[:, 0], a[:, 1]]).sum())
    return total, cuts


def dist(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    return {
        "n": len(v),
        "median": round(float(np.median(v)), 4),
        "p95": round(float(np.percentile(v, 95)), 4),
        "max": round(float(v.max()), 4),
    }


class Timed:
    """Wall time spent in the A* searches (every GridSearch, stamped ones included)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.calls = 0
        cls = getattr(astar_mod, "GridSearch", None)  # absent before the A* kernel
        self._orig = cls.paths_to if cls is not None else None

    def __enter__(self) -> Timed:
        orig = self._orig
        if orig is None:
            return self

        def timed(search: Any, goal: Any, starts: Any) -> Any:
            t = time.perf_counter()
            try:
                return orig(search, goal, starts)
            finally:
                self.seconds += time.perf_counter() - t
                self.calls += 1

        astar_mod.GridSearch.paths_to = timed  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        if self._orig is not None:
            astar_mod.GridSearch.paths_to = self._orig  # type: ignore[method-assign]


def label_params(params: Path) -> tuple[LabelConfig, SplitConfig, Any]:
    """The label and split sections of ``params`` and the sample clouds' spec (shard crop and
    voxel, metrics obstacle band), as the label stage builds them."""
    from pipeline.config import from_section, section
    from pipeline.labelling.clouds import CloudSpec

    return (
        from_section(LabelConfig, section("label", params)),
        from_section(SplitConfig, section("split", params)),
        CloudSpec.from_params(params),
    )


def load_bag(root: Path, params: Path, bag: str | None) -> dict[str, Any]:
    """The DAG's labelling inputs for one bag under ``root`` (extract/register/map)."""
    from pipeline.io.extracted import ExtractFolder
    from pipeline.labelling.anchors import select_anchors
    from pipeline.labelling.inputs import load_poses
    from pipeline.labelling.labeller import OCCUPANCY, _clearance
    from pipeline.labelling.repair import anchor_obstacles
    from pipeline.labelling.split import BlockSplit

    folders = sorted(p for p in (root / "extract").iterdir() if (p / "manifest.json").is_file())
    folder = next(f for f in folders if bag is None or f.name == bag)
    ef = ExtractFolder(folder)
    cfg, split_cfg, spec = label_params(params)
    poses = load_poses(root / "register" / folder.name, len(ef.scan_stamps))
    anchors = select_anchors(str(folder), ef.scan_stamps, ef.scan_n_points, ef.odom(), poses, cfg)
    occ = OccupancyMap.load(root / "map" / folder.name / OCCUPANCY)
    split = BlockSplit.for_anchors(anchors.pose[:, :2], split_cfg)
    t = time.perf_counter()
    obstacles = anchor_obstacles(ef, poses, anchors.frames, spec)
    return {
        "bag": folder.name,
        "cfg": cfg,
        "occ": occ,
        "pose": anchors.pose,
        "split": split,
        "is_test": split.is_test(anchors.pose[:, :2]),
        "obstacles": obstacles,
        "check": spec.clearance,
        "clearance_cost": _clearance(root / "map" / folder.name),
        "clouds_s": time.perf_counter() - t,
    }


def time_stage(root: Path, params: Path, bag: str, threads: int) -> dict[str, Any]:
    """The label stage's whole work for one bag (``label_bag`` into a temporary folder)."""
    import tempfile

    from pipeline.io.extracted import ExtractFolder
    from pipeline.labelling.labeller import label_bag

    cfg, split_cfg, spec = label_params(params)
    ef = ExtractFolder(root / "extract" / bag)
    with tempfile.TemporaryDirectory(prefix="bench-label-") as tmp:
        t = time.perf_counter()
        result = label_bag(
            ef, root / "register" / bag, root / "map" / bag, Path(tmp) / bag, cfg, split_cfg,
            None, "bench", spec, threads,
        )  # fmt: skip
        seconds = time.perf_counter() - t
    n = sum(result.samples.values())
    return {
        "threads": threads,
        "labels": n,
        "seconds": round(seconds, 3),
        "labels_per_s": round(n / seconds, 1) if seconds > 0 else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=None, help="DAG outputs (extract/register/map)")
    ap.add_argument("--bag", default=None, help="bag id under ROOT/extract (default: the first)")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--world", choices=("sim", "boxes"), default=None)
    ap.add_argument("--size-m", type=float, default=120.0, help="side of the boxes world")
    ap.add_argument("--anchors", type=int, default=300, help="synthetic worlds only")
    ap.add_argument("--share", type=int, default=None, help="override anchors_per_search")
    ap.add_argument("--baseline-max", type=int, default=300, help="labels timed for the baseline")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--threads", type=int, default=None, help="search threads (default: this process's CPUs)"
    )
    ap.add_argument("--out", type=Path, default=OUT / "label.json")
    ap.add_argument(
        "--trace-memory",
        action="store_true",
        help="tracemalloc peaks per phase (slows numpy-heavy code: timings are then off)",
    )
    args = ap.parse_args()
    trace = tracemalloc if args.trace_memory else None
    threads = args.threads if args.threads is not None else available_cpus()

    import pyastar2d  # dev extra: the baseline only

    from pipeline.labelling.repair import _stamped, _start, hits, repair_labels

    root = args.root
    if root is None and args.world is None and Path("extract").is_dir():
        root = Path(".")
    if root is not None:
        w = load_bag(root, args.params, args.bag)
        occ, pose, cfg = w["occ"], w["pose"], w["cfg"]
        split, is_test, obstacles = w["split"], w["is_test"], w["obstacles"]
        workload = {"root": str(root), "bag": w["bag"], "clouds_s": round(w["clouds_s"], 3)}
    else:
        world = args.world or "sim"
        occ = sim_map(args.seed) if world == "sim" else make_map(args.size_m, args.seed)
        pose = drive(occ, args.anchors, args.seed + 1)
        cfg = LabelConfig()
        split, is_test, obstacles = None, np.zeros(len(pose), bool), None
        workload = {"world": world}
    if args.share is not None:
        import dataclasses

        cfg = dataclasses.replace(cfg, anchors_per_search=args.share)
    # compile (or load the cached) search kernel outside the timings
    astar(np.zeros((3, 3), np.float32), np.zeros((3, 3), bool), (0, 0), (2, 2))

    if trace:
        trace.start()
    t0 = time.perf_counter()
    ctx = MapContext.build(occ, cfg)
    t_build = time.perf_counter() - t0

    def ours(n_threads: int) -> tuple[Labels, Labels, Counter[str], float, float, Timed]:
        # a fresh context each time: every run pays for its landmark fields
        ctx = MapContext.build(occ, cfg)
        with Timed() as timed:
            t1 = time.perf_counter()
            rng = np.random.default_rng(args.seed)
            planned = plan_labels(ctx, pose, is_test, split, cfg, rng, threads=n_threads)
            t_plan = time.perf_counter() - t1
            t2 = time.perf_counter()
            checked: Counter[str] = Counter()
            labels: Labels = planned
            if obstacles is not None:
                labels, checked = repair_labels(
                    ctx, planned, pose, obstacles, is_test, split, cfg, w["check"],
                    w["clearance_cost"],
                )  # fmt: skip
            t_repair = time.perf_counter() - t2
        return planned, labels, checked, t_plan, t_repair, timed

    planned, labels, checked, t_plan, t_repair, timed = ours(threads)
    peak_ours = trace.get_traced_memory()[1] if trace else 0
    if trace:
        trace.stop()
    n = len(labels.anchor)
    t_ours = t_plan + t_repair
    _, one_labels, _, t_plan1, t_repair1, _ = ours(1)
    same_labels = bool(
        np.array_equal(one_labels.anchor, labels.anchor)
        and np.array_equal(one_labels.traj, labels.traj)
        and np.array_equal(one_labels.goal_xy, labels.goal_xy)
    )
    t_ours1 = t_plan1 + t_repair1
    stage = time_stage(root, args.params, w["bag"], threads) if root is not None else None

    # baseline: ours' planned pairs, one pyastar2d search each on the full grid
    weights = np.where(ctx.passable, 1.0 + occ.cost, np.inf).astype(np.float32)
    starts, _ = ctx.start_cells(pose[:, :2], cfg.snap_radius_m)
    m_all = len(planned.anchor)
    pick = np.unique(np.linspace(0, m_all - 1, min(m_all, args.baseline_max)).astype(np.int64))
    pick = pick if m_all else np.zeros(0, np.int64)
    res = occ.resolution
    if trace:
        trace.start()
    tb = time.perf_counter()
    base_ok = 0
    base_drop: Counter[str] = Counter()
    base_cells: dict[int, np.ndarray] = {}
    for i in pick:
        a = int(planned.anchor[i])
        s, g = starts[a], occ.world_to_cell(planned.goal_xy[i])
        sc, gc = (int(s[0]), int(s[1])), (int(g[0]), int(g[1]))
        cells = pyastar2d.astar_path(weights, sc, gc, allow_diagonal=True)
        if cells is None:
            base_drop["unreachable"] += 1
            continue
        cells = np.asarray(cells, dtype=np.int64)
        base_cells[int(i)] = cells
        traj, _ = finish_label(ctx, pose[a], cells, cfg)
        if traj is None:
            base_drop["label_collides"] += 1
            continue
        train = not bool(is_test[a])
        if train and enters_test_block(split, pose[a], traj, res):
            base_drop["train_label_in_test_block"] += 1
            continue
        if obstacles is not None and hits(traj, obstacles[a], w["check"]):
            local = _stamped(ctx, pose[a], obstacles[a], cfg, *w["clearance_cost"])
            lw = np.where(
                ~local.occ.lethal & np.isfinite(local.occ.cost), 1.0 + local.occ.cost, np.inf
            ).astype(np.float32)
            ls, good = _start(local, pose[a], cfg)
            again = (
                pyastar2d.astar_path(lw, (int(ls[0]), int(ls[1])), gc, allow_diagonal=True)
                if good
                else None
            )
            traj = None
            if again is not None:
                traj, _ = finish_label(local, pose[a], np.asarray(again, dtype=np.int64), cfg)
            if (
                traj is None
                or hits(traj, obstacles[a], w["check"])
                or (train and enters_test_block(split, pose[a], traj, res))
            ):
                base_drop["label_hits_own_cloud"] += 1
                continue
        base_ok += 1
    t_base = time.perf_counter() - tb
    peak_base = trace.get_traced_memory()[1] if trace else 0
    if trace:
        trace.stop()

    # how the two searches differ (outside the timings)
    len_diff: list[float] = []
    excess: list[float] = []
    cuts = 0
    for i, cells in base_cells.items():
        a = int(planned.anchor[i])
        g = occ.world_to_cell(planned.goal_xy[i])
        sa = starts[a]
        ours_path = astar(occ.cost, occ.lethal, (int(sa[0]), int(sa[1])), (int(g[0]), int(g[1])))
        if ours_path is None:
            continue
        ours_cost, _ = model_cost(occ.cost, occ.lethal, ours_path)
        len_diff.append(abs(path_length_m(cells, res) - float(planned.astar_length_m[i])))
        c, k = model_cost(occ.cost, occ.lethal, cells)
        cuts += int(k > 0)
        excess.append(c / ours_cost - 1.0)

    m = len(pick)
    ours_rate = n / t_ours if t_ours > 0 else float("nan")
    ours_rate1 = len(one_labels.anchor) / t_ours1 if t_ours1 > 0 else float("nan")
    base_rate = m / t_base if t_base > 0 else float("nan")
    goals_local = np.stack(
        [to_local(pose[a], g) for a, g in zip(labels.anchor, labels.goal_xy, strict=True)]
    ) if n else np.zeros((0, 2))  # fmt: skip
    test_rows = is_test[labels.anchor]
    ahead = goals_local[:, 0] > 0
    dists = np.linalg.norm(goals_local, axis=1)
    distinct = len({(float(x), float(y)) for x, y in labels.goal_xy})
    report = {
                **workload,
                "map_cells": list(occ.shape),
                "load_average_1m": round(os.getloadavg()[0], 2),
                "cpus": os.cpu_count(),
                "threads": threads,
                "resolution_m": res,
                "anchors": len(pose),
                "goals_per_anchor": cfg.goals_per_anchor,
                "anchors_per_search": cfg.anchors_per_search,
                "own_cloud_check": obstacles is not None,
                "labels": n,
                "samples": {"train": int((~test_rows).sum()), "test": int(test_rows.sum())},
                "distinct_goals": distinct,
                "distinct_goal_share": round(distinct / n, 3) if n else None,
                "goals_ahead_share": {
                    "train": round(float(ahead[~test_rows].mean()), 3)
                    if (~test_rows).any()
                    else None,
                    "test": round(float(ahead[test_rows].mean()), 3) if test_rows.any() else None,
                },
                "goal_bearing": dict(getattr(planned, "goal_bearing", {})),
                "goal_dist_m": {
                    "mean": round(float(dists.mean()), 2) if n else None,
                    "max": round(float(dists.max()), 2) if n else None,
                },
                "searches": {"plan": planned.searches, "all": timed.calls},
                "map_build_s": round(t_build, 3),
                "ours_s": {
                    "plan": round(t_plan, 3),
                    "own_cloud_check_and_repair": round(t_repair, 3),
                    # summed over the search threads (can exceed the plan's wall time)
                    "search_thread_seconds": round(timed.seconds, 3),
                },
                "ours_labels_per_s": round(ours_rate, 1),
                "ours_labels_per_s_incl_build": round(n / (t_ours + t_build), 1),
                "ours_1_thread_s": {"plan": round(t_plan1, 3), "repair": round(t_repair1, 3)},
                "ours_1_thread_labels_per_s": round(ours_rate1, 1),
                "threads_give_the_same_labels": same_labels,
                "stage": stage,
                "stage_labels_per_s": stage["labels_per_s"] if stage else None,
                "baseline_labels": m,
                "baseline_ok": base_ok,
                "baseline_dropped": dict(base_drop),
                "baseline_s": round(t_base, 3),
                "baseline_labels_per_s": round(base_rate, 1),
                "speedup": round(ours_rate / base_rate, 2),
                "speedup_1_thread": round(ours_rate1 / base_rate, 2),
                "baseline_vs_ours_length_abs_diff_m": dist(len_diff),
                "baseline_path_excess_cost_under_our_model": dist(excess),
                "baseline_paths_cutting_a_corner": cuts,
                "peak_tracemalloc_mb": {
                    "ours": round(peak_ours / 2**20, 1),
                    "baseline": round(peak_base / 2**20, 1),
                }
                if trace
                else None,
                "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                "dropped": dict(labels.dropped),
                "own_cloud": dict(checked),
                "goal_tries": dict(planned.goal_tries),
    }  # fmt: skip
    text = json.dumps(report, indent=1)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
