"""Is a dataset fit to compare planners? Per-split adequacy figures (DESIGN §9).

The shard stage computes them once, while each sample's cloud is in memory, and writes
them under :data:`ADEQUACY_KEY` in ``meta/stats.json`` (``load_stats`` skips keys that
start with ``_``, so the normalization readers are unaffected). ``drift-data stats``
and ``drift-data validate`` recompute them from the shards with the same
:class:`AdequacyAccumulator`.

Every collision is scored by the project's one metric implementation,
:mod:`drift.metrics` (the straight line to ``goal_local`` with
:func:`~drift.metrics.straight_line` and :func:`~drift.metrics.collisions`, the ground
truth with :func:`~drift.metrics.per_sample` / :func:`~drift.metrics.summarize`, the
obstacle points with :func:`~drift.metrics.obstacle_band`). That module is numpy-only
and imports nothing of ``pipeline`` but ``pipeline.geometry.obstacles``.

Layout of one split's entry (``splits.<split>``)::

    samples, anchors            rows; distinct (bag_id, stamp_ns)
    places                      distinct (bag_id, floor(x / place_m), floor(y / place_m)) of
                                the anchor position in its bag's odom frame (null: no poses)
    bags, worlds                distinct bag ids (a bag is its own world: its own odom frame)
    per_bag                     {bag_id: {samples, anchors, places}}
    largest_bag                 {bag_id, samples_share, places_share} (shares in [0, 1])
    goal_bearing                {bin_deg, edges_deg, counts, ahead_share}: atan2 of goal_local
                                in the anchor frame; ahead = x > 0
    path_length                 {edges_m, counts, missing} of astar_length_m (counts[i] is
                                [edges[i], edges[i+1]), the last count is >= edges[-1]); null
                                when the A* lengths are unknown (they live in the labels)
    distinct_goals_share        distinct (bag_id, 1 m cell of goal_far in odom) / samples
    line                        {hits, hit_rate, PCR}: the straight line to goal_local,
                                resampled to 16 waypoints, against the obstacle band
    ground_truth                drift.metrics.summarize of traj_gt scored as a prediction
                                (n, FDE, LF, LF_abs_dev, Jerk, jerk_dt, PCR, ISR)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from drift import metrics as M
from pipeline.errors import InputNotFoundError
from schemas import check_version

if TYPE_CHECKING:
    from collections.abc import Iterable

    from pipeline.geometry.obstacles import ObstacleBand

#: the key of the adequacy figures in ``meta/stats.json``
ADEQUACY_KEY: Final = "_adequacy"
#: bump when a figure's meaning changes
ADEQUACY_VERSION: Final = 1
#: side of a place: anchors 0.3 s apart on one drive are nearly the same scene
PLACE_M: Final = 1.0
#: side of the odom-frame cell that makes two goals the same goal
GOAL_CELL_M: Final = 1.0
BEARING_BIN_DEG: Final = 30
#: A* path length bins (m); the last bin is open
PATH_EDGES_M: Final = (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
#: waypoints of the straight line (as many as a trajectory has)
LINE_WAYPOINTS: Final = 16
LABELS_FILE: Final = "labels.parquet"

_GT_KEYS = ("fde", "lf", "jerk", "collided", "success")
_TABLE_COLUMNS = ("bag_id", "stamp_ns", "goal_local", "goal_far", "traj_gt", "lidar_xyz")


@dataclass
class _Split:
    bag: list[str] = field(default_factory=list)
    stamp: list[int] = field(default_factory=list)
    goal_local: list[np.ndarray] = field(default_factory=list)
    anchor: list[np.ndarray] = field(default_factory=list)
    goal_far: list[np.ndarray] = field(default_factory=list)
    astar: list[float] = field(default_factory=list)
    line_hit: list[bool] = field(default_factory=list)
    gt: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in _GT_KEYS})


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class AdequacyAccumulator:
    """Collects one row per sample and summarizes each split (see the module docstring).

    Args:
        metrics: the metric constants (params.yaml ``metrics``) the collisions are scored by.
    """

    def __init__(self, metrics: M.MetricsConfig | None = None) -> None:
        self.metrics = metrics or M.MetricsConfig()
        self.band: ObstacleBand = M.band(self.metrics)
        self._splits: dict[str, _Split] = {}

    def obstacles(self, xyz: np.ndarray) -> np.ndarray:
        """The (K, 3) obstacle points of one (N, 3) sample cloud (the metric's band)."""
        return M.obstacle_band(xyz, self.metrics)

    def add(
        self,
        split: str,
        bag_id: str,
        stamp_ns: int,
        goal_local: np.ndarray,
        traj_gt: np.ndarray,
        obstacles: np.ndarray,
        *,
        anchor_pose: np.ndarray | None = None,
        goal_far: np.ndarray | None = None,
        astar_length_m: float | None = None,
    ) -> None:
        """Score one sample: its straight line and its ground truth against ``obstacles``.

        Args:
            split: the sample's split.
            bag_id, stamp_ns: its bag and anchor stamp (an anchor is one (bag, stamp)).
            goal_local: (2,) the local goal; traj_gt: (16, 2) the label.
            obstacles: (K, 3) obstacle points of its cloud (:meth:`obstacles`).
            anchor_pose: (3,) x, y, yaw in the bag's odom frame, if known.
            goal_far: (2,) the sampled goal in the local frame, if known.
            astar_length_m: the A* path length to the goal, if known.
        """
        s = self._splits.setdefault(split, _Split())
        goal = np.asarray(goal_local, dtype=np.float64).reshape(1, 2)
        gt = np.asarray(traj_gt, dtype=np.float64).reshape(1, -1, 2)
        obst = [np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)]
        cfg = self.metrics
        line = M.collisions(
            M.straight_line(goal, LINE_WAYPOINTS), obst, cfg.collision_radius, cfg.densify_m
        )
        scored = M.per_sample(gt, gt, goal, obst, cfg)
        s.bag.append(str(bag_id))
        s.stamp.append(int(stamp_ns))
        s.goal_local.append(goal[0])
        nan3 = np.full(3, np.nan)
        s.anchor.append(nan3 if anchor_pose is None else np.asarray(anchor_pose, np.float64))
        s.goal_far.append(np.full(2, np.nan) if goal_far is None else np.asarray(goal_far))
        s.astar.append(math.nan if astar_length_m is None else float(astar_length_m))
        s.line_hit.append(bool(line[0]))
        for k in _GT_KEYS:
            s.gt[k].append(float(scored[k][0]))

    def merge(self, other: AdequacyAccumulator) -> None:
        """Append ``other``'s rows after this one's (split by split), as if they had been
        added here in that order."""
        for name, theirs in other._splits.items():
            mine = self._splits.setdefault(name, _Split())
            for f in fields(_Split):
                if f.name == "gt":
                    for k in _GT_KEYS:
                        mine.gt[k].extend(theirs.gt[k])
                else:
                    getattr(mine, f.name).extend(getattr(theirs, f.name))

    def result(self, splits: Iterable[str] | None = None) -> dict[str, Any]:
        """The adequacy record: settings plus one entry per split (all splits by default)."""
        names = list(splits) if splits is not None else sorted(self._splits)
        return {
            "version": ADEQUACY_VERSION,
            "place_m": PLACE_M,
            "goal_cell_m": GOAL_CELL_M,
            "line_waypoints": LINE_WAYPOINTS,
            "metrics": asdict(self.metrics),
            "splits": {n: _summary(self._splits.get(n, _Split()), self.metrics) for n in names},
        }


def _cells(bag_codes: np.ndarray, xy: np.ndarray, side: float) -> np.ndarray:
    """(n, 3) int64 rows (bag code, cell x, cell y)."""
    ij = np.floor(xy / side).astype(np.int64)
    return np.column_stack([bag_codes, ij])


def _n_unique_rows(rows: np.ndarray) -> int:
    return len(np.unique(rows, axis=0)) if len(rows) else 0


def _summary(s: _Split, cfg: M.MetricsConfig) -> dict[str, Any]:
    n = len(s.bag)
    bag_names, codes = np.unique(np.asarray(s.bag, dtype=str), return_inverse=True)
    codes = codes.astype(np.int64)
    stamps = np.asarray(s.stamp, dtype=np.int64)
    anchors_rows = np.column_stack([codes, stamps]) if n else np.zeros((0, 2), np.int64)
    anchor = np.asarray(s.anchor, dtype=np.float64).reshape(n, 3)
    posed = bool(n) and bool(np.isfinite(anchor[:, :2]).all())
    places_rows = _cells(codes, anchor[:, :2], PLACE_M) if posed else None

    per_bag: dict[str, dict[str, int | None]] = {}
    for b, name in enumerate(bag_names):
        sel = codes == b
        per_bag[str(name)] = {
            "samples": int(sel.sum()),
            "anchors": _n_unique_rows(anchors_rows[sel]),
            "places": _n_unique_rows(places_rows[sel]) if places_rows is not None else None,
        }
    places = _n_unique_rows(places_rows) if places_rows is not None else None
    largest: dict[str, Any] | None = None
    if per_bag:
        top = max(sorted(per_bag), key=lambda b: int(per_bag[b]["samples"] or 0))
        top_places = per_bag[top]["places"]
        largest = {
            "bag_id": top,
            "samples_share": int(per_bag[top]["samples"] or 0) / n,
            "places_share": top_places / places if places and top_places is not None else None,
        }

    goal = np.asarray(s.goal_local, dtype=np.float64).reshape(n, 2)
    edges_deg = list(range(-180, 181, BEARING_BIN_DEG))
    bearing = np.degrees(np.arctan2(goal[:, 1], goal[:, 0]))
    counts, _ = np.histogram(bearing, bins=edges_deg)
    goal_bearing = {
        "bin_deg": BEARING_BIN_DEG,
        "edges_deg": edges_deg,
        "counts": counts.astype(int).tolist(),
        "ahead_share": float((goal[:, 0] > 0).mean()) if n else None,
    }

    astar = np.asarray(s.astar, dtype=np.float64)
    path_length: dict[str, Any] | None = None
    if n and np.isfinite(astar).any():
        known = astar[np.isfinite(astar)]
        bins = [*PATH_EDGES_M, math.inf]
        path_length = {
            "edges_m": list(PATH_EDGES_M),
            "counts": np.histogram(known, bins=bins)[0].astype(int).tolist(),
            "missing": int(n - len(known)),
        }

    goal_far = np.asarray(s.goal_far, dtype=np.float64).reshape(n, 2)
    distinct_goals: float | None = None
    if posed and np.isfinite(goal_far).all():
        c, si = np.cos(anchor[:, 2]), np.sin(anchor[:, 2])
        world = np.column_stack(
            [
                anchor[:, 0] + c * goal_far[:, 0] - si * goal_far[:, 1],
                anchor[:, 1] + si * goal_far[:, 0] + c * goal_far[:, 1],
            ]
        )
        distinct_goals = _n_unique_rows(_cells(codes, world, GOAL_CELL_M)) / n

    hits = int(np.sum(s.line_hit))
    ground_truth: dict[str, Any] | None = None
    if n:
        values = {k: np.asarray(v) for k, v in s.gt.items()}
        values["collided"] = values["collided"].astype(bool)
        values["success"] = values["success"].astype(bool)
        ground_truth = {
            k: _finite(v) if isinstance(v, float) else v
            for k, v in M.summarize(values, cfg).items()
        }
    return {
        "samples": n,
        "anchors": _n_unique_rows(anchors_rows),
        "places": places,
        "bags": len(bag_names),
        "worlds": len(bag_names),
        "per_bag": per_bag,
        "largest_bag": largest,
        "goal_bearing": goal_bearing,
        "path_length": path_length,
        "distinct_goals_share": distinct_goals,
        "line": {
            "hits": hits,
            "hit_rate": hits / n if n else None,
            "PCR": 100.0 * hits / n if n else None,
        },
        "ground_truth": ground_truth,
    }


def label_lookup(labels: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted sample ids, their (n, 3) ``anchor_pose`` and (n,) ``astar_length_m``.

    Read from every ``<bag_id>/labels.parquet`` under ``labels`` (the output of
    ``drift-data label``), for the figures the shards do not carry.
    """
    files = sorted(Path(labels).glob(f"*/{LABELS_FILE}"))
    if not files:
        raise InputNotFoundError(
            f"{labels}: no */{LABELS_FILE}; pass the output folder of 'drift-data label'"
        )
    ids: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    lengths: list[np.ndarray] = []
    for f in files:
        check_version("labels", pq.read_schema(f).metadata, str(f))
        t = pq.read_table(f, columns=["sample_id", "anchor_pose", "astar_length_m"])
        ids.append(np.asarray(t.column("sample_id").to_pylist(), dtype=str))
        pose = t.column("anchor_pose").to_pylist()
        poses.append(
            np.array([p if p is not None else [np.nan] * 3 for p in pose], dtype=np.float64)
        )
        lengths.append(
            np.asarray(t.column("astar_length_m").to_numpy(zero_copy_only=False), np.float64)
        )
    all_ids = np.concatenate(ids)
    order = np.argsort(all_ids, kind="stable")
    return (
        all_ids[order],
        np.concatenate(poses).reshape(-1, 3)[order],
        np.concatenate(lengths)[order],
    )


def add_table(
    acc: AdequacyAccumulator,
    split: str,
    table: pa.Table,
    *,
    anchor_pose: np.ndarray | None = None,
    astar_length_m: np.ndarray | None = None,
) -> None:
    """Score every row of a samples ``table`` (one shard, or a batch of one).

    Rows of one anchor share its cloud, and the shards keep them together, so the
    obstacle points are computed once per run of (bag_id, stamp_ns, point count).

    Args:
        acc: the accumulator to add to.
        split: the rows' split.
        table: samples rows (at least bag_id, stamp_ns, goal_local, goal_far, traj_gt,
            lidar_xyz).
        anchor_pose: (rows, 3) anchor poses in the odom frame (NaN rows where unknown).
        astar_length_m: (rows,) A* path lengths (NaN where unknown).
    """
    from pipeline.shards.reader import table_arrays

    a = table_arrays(table.select(list(_TABLE_COLUMNS)))
    last: tuple[str, int, int] | None = None
    obst = np.zeros((0, 3))
    for i in range(table.num_rows):
        xyz = a["lidar_xyz"][i]
        key = (str(a["bag_id"][i]), int(a["stamp_ns"][i]), len(xyz))
        if key != last:
            obst, last = acc.obstacles(xyz), key
        acc.add(
            split,
            key[0],
            key[1],
            a["goal_local"][i],
            a["traj_gt"][i],
            obst,
            anchor_pose=None if anchor_pose is None else anchor_pose[i],
            goal_far=a["goal_far"][i],
            astar_length_m=None if astar_length_m is None else float(astar_length_m[i]),
        )
