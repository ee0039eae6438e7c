"""``drift-data label``: one bag's extract + poses + map -> ``labels.parquet`` (DESIGN §4)."""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.atomic import params_hash, sha256_file, write_table
from pipeline.errors import MissingDataError
from pipeline.grids.occupancy_map import OccupancyMap
from pipeline.io.extracted import LIDAR_ODOM, ODOM, SCANS, TF_STATIC
from pipeline.labelling.anchors import select_anchors
from pipeline.labelling.inputs import POSES, load_poses
from pipeline.labelling.planner import MapContext, plan_labels, to_local
from pipeline.labelling.repair import anchor_obstacles, repair_labels
from pipeline.labelling.split import TEST, TRAIN, BlockSplit
from schemas import schema_metadata, spec

if TYPE_CHECKING:
    from pathlib import Path

    from pipeline.io.extracted import ExtractFolder
    from pipeline.labelling.clouds import CloudSpec
    from pipeline.labelling.config import LabelConfig, SplitConfig

LABELS = "labels.parquet"
PLOT = "labels.png"
OCCUPANCY = "occupancy.npz"
INPUTS_KEY = "inputs_hash"
#: bump when labelling logic changes what it writes, so re-runs do not skip stale labels
STAGE_VERSION = "3"


@dataclass
class BagResult:
    """What labelling one bag produced (the bag's entry of report.json)."""

    bag_id: str
    anchors_considered: int = 0
    anchors: int = 0
    anchors_dropped: Counter[str] = field(default_factory=Counter)
    samples: dict[str, int] = field(default_factory=dict)
    labels_dropped: Counter[str] = field(default_factory=Counter)
    goal_tries: Counter[str] = field(default_factory=Counter)
    goal_bearing: Counter[str] = field(default_factory=Counter)
    distinct_goals: int = 0
    goals_ahead: dict[str, float | None] = field(default_factory=dict)
    searches: int = 0
    cloud_check: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0
    skipped: bool = False

    def report(self) -> dict[str, Any]:
        n = sum(self.samples.values())
        return {
            "anchors_considered": self.anchors_considered,
            "anchors": self.anchors,
            "anchors_dropped": dict(sorted(self.anchors_dropped.items())),
            "samples": dict(self.samples),
            "labels_dropped": dict(sorted(self.labels_dropped.items())),
            "unreachable_goals_resampled": int(self.goal_tries.get("unreachable", 0)),
            "goal_draws_rejected": {
                k: v for k, v in sorted(self.goal_tries.items()) if k != "accepted"
            },
            "goal_bearing": dict(sorted(self.goal_bearing.items())),
            "distinct_goals": self.distinct_goals,
            "distinct_goal_share": round(self.distinct_goals / n, 3) if n else None,
            "goals_ahead_share": dict(self.goals_ahead),
            "searches": self.searches,
            "own_cloud_check": dict(sorted(self.cloud_check.items())),
            "seconds": round(self.seconds, 3),
            "labels_per_s": round(n / self.seconds, 1) if self.seconds > 0 else None,
            "skipped_unchanged": self.skipped,
        }


def inputs_hash(
    folder: ExtractFolder, register_dir: Path, map_dir: Path, params: dict[str, Any]
) -> str:
    """Hash of everything a bag's labels depend on."""
    h = hashlib.sha256(f"{STAGE_VERSION}:{params_hash(params)}".encode())
    for path in (
        folder.path / SCANS,
        folder.path / ODOM,
        folder.path / TF_STATIC,
        register_dir / POSES,
        map_dir / OCCUPANCY,
    ):
        h.update(path.name.encode())
        h.update(sha256_file(path).encode() if path.is_file() else b"-")
    lidar_odom = register_dir / LIDAR_ODOM  # only bags registered with --odometry lidar
    if lidar_odom.is_file():
        h.update(lidar_odom.name.encode() + sha256_file(lidar_odom).encode())
    return h.hexdigest()[:16]


def existing_hash(path: Path) -> str | None:
    """The inputs hash stored in an existing labels.parquet (None if absent/unreadable)."""
    if not path.is_file():
        return None
    try:
        md = pq.ParquetFile(path).schema_arrow.metadata or {}
    except (OSError, pa.ArrowInvalid):
        return None
    value = md.get(INPUTS_KEY.encode())
    return value.decode() if value else None


def _bag_seed(seed: int, bag_id: str) -> np.random.Generator:
    salt = int.from_bytes(hashlib.blake2b(bag_id.encode(), digest_size=8).digest(), "big")
    return np.random.default_rng(np.random.SeedSequence([int(seed), salt]))


def label_bag(
    folder: ExtractFolder,
    register_dir: Path,
    map_dir: Path,
    out_dir: Path,
    cfg: LabelConfig,
    split_cfg: SplitConfig,
    bag_is_test: bool | None,
    digest: str,
    clouds: CloudSpec | None = None,
    threads: int = 1,
) -> BagResult:
    """Label one bag and write ``out_dir/labels.parquet`` and ``labels.png``.

    Args:
        folder: the bag's extract folder.
        register_dir: ``register/<bag_id>``.
        map_dir: ``map/<bag_id>``.
        out_dir: ``labels/<bag_id>``.
        cfg: the label section.
        split_cfg: the split section.
        bag_is_test: with ``split.by: bag``, whether this bag is held out (None for blocks).
        digest: the inputs hash stored in the output.
        clouds: when given, every label is checked against the obstacle points of its
            own sample cloud (built as the shard stage builds ``lidar_xyz``) with the
            metric's collision test, and re-planned or dropped when it fails
            (:mod:`pipeline.labelling.repair`).
        threads: with 2 or more, the A* searches run in that many threads, and the
            sample clouds are built in another while the labels are planned. The
            output is the same bytes with any number.

    Raises:
        MissingDataError: no motion source, all scans empty, too short, no free
            space around the robot, or no anchor survives.
    """
    t0 = time.perf_counter()
    where = str(folder.path)
    folder = folder.with_lidar_odometry(register_dir)  # register --odometry lidar
    folder.require_odometry()
    odom = folder.odom()
    stamps = folder.scan_stamps
    if not (folder.scan_n_points > 0).any():
        raise MissingDataError(
            f"{where}: every scan is empty (no LiDAR points in {len(stamps)} scans); "
            "nothing to label: re-extract with the right '--lidar-topic TOPIC'"
        )
    poses = load_poses(register_dir, len(stamps))
    occ = OccupancyMap.load(map_dir / OCCUPANCY)
    anchors = select_anchors(where, stamps, folder.scan_n_points, odom, poses, cfg)
    result = BagResult(folder.bag_id, anchors_considered=anchors.candidates)
    result.anchors_dropped.update(anchors.dropped)
    if len(anchors) == 0:
        raise MissingDataError(
            f"{where}: no anchor survives ({_fmt(anchors.dropped)} of {anchors.candidates} "
            "dropped); check the odometry and the registered poses for gaps"
        )
    ctx = MapContext.build(occ, cfg)
    _, ok = ctx.start_cells(anchors.pose[:, :2], cfg.snap_radius_m)
    if not ok.any():
        raise MissingDataError(
            f"{map_dir / OCCUPANCY}: no free space around the robot (every anchor is "
            f"more than {cfg.snap_radius_m:g} m inside lethal or unknown cells, or off "
            "the map); check the map's inflation radius and height band, then re-run "
            "'drift-data map --force'"
        )
    if bag_is_test is None:
        split: BlockSplit | None = BlockSplit.for_anchors(anchors.pose[:, :2], split_cfg)
        is_test = split.is_test(anchors.pose[:, :2]) if split else np.zeros(len(anchors), bool)
    else:
        split = None
        is_test = np.full(len(anchors), bag_is_test)
    rng = _bag_seed(cfg.seed, folder.bag_id)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="clouds") as side:
        # the clouds stream the bag's scans while the searches run (numba, no GIL)
        building = (
            side.submit(anchor_obstacles, folder, poses, anchors.frames, clouds)
            if clouds is not None and threads > 1
            else None
        )
        labels = plan_labels(ctx, anchors.pose, is_test, split, cfg, rng, threads=threads)
        obstacles = building.result() if building is not None else None
    if clouds is not None:
        if obstacles is None:
            obstacles = anchor_obstacles(folder, poses, anchors.frames, clouds)
        labels, checked = repair_labels(
            ctx,
            labels,
            anchors.pose,
            obstacles,
            is_test,
            split,
            cfg,
            clouds.clearance,
            _clearance(map_dir),
        )
        result.cloud_check.update(checked)
    result.anchors = int(ok.sum())
    if (~ok).any():
        result.anchors_dropped["anchor_in_obstacle"] += int((~ok).sum())
    result.labels_dropped.update(
        {k: v for k, v in labels.dropped.items() if k != "anchor_in_obstacle"}
    )
    result.goal_tries.update(labels.goal_tries)
    result.goal_bearing.update(labels.goal_bearing)
    result.distinct_goals = len({(float(x), float(y)) for x, y in labels.goal_xy})
    result.searches = labels.searches
    table = _table(folder.bag_id, anchors, labels, is_test, digest)
    split_col = table.column("split").to_pylist()
    result.samples = {TRAIN: split_col.count(TRAIN), TEST: split_col.count(TEST)}
    ahead = np.asarray([float(g[0]) > 0 for g in table.column("goal_far").to_pylist()], dtype=bool)
    splits = np.asarray(split_col)
    result.goals_ahead = {
        s: (round(float(ahead[splits == s].mean()), 3) if (splits == s).any() else None)
        for s in (TRAIN, TEST)
    }
    if table.num_rows == 0:
        raise MissingDataError(
            f"{where}: no label could be made ({_fmt(result.labels_dropped)}); "
            "see labels/report.json"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    result.seconds = time.perf_counter() - t0
    from pipeline.labelling.plot import plot_labels

    plot_labels(out_dir / PLOT, occ, poses.track()[1][:, :2], anchors, labels, split, cfg)
    # the table goes last: its inputs hash is what a re-run trusts
    write_table(out_dir / LABELS, table)
    return result


def _clearance(map_dir: Path) -> tuple[float, float]:
    """The map's clearance weight and decay (from its report.json; defaults otherwise)."""
    from pipeline.grids.mapping import MapConfig

    d = MapConfig()
    try:
        params = json.loads((map_dir / "report.json").read_text()).get("params") or {}
    except (OSError, json.JSONDecodeError, AttributeError):
        params = {}
    return (
        float(params.get("clearance_weight", d.clearance_weight)),
        float(params.get("clearance_decay_m", d.clearance_decay_m)),
    )


def _fmt(counts: Counter[str]) -> str:
    return ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "none"


def _table(bag_id: str, anchors: Any, labels: Any, is_test: np.ndarray, digest: str) -> pa.Table:
    a = labels.anchor
    n = len(a)
    order = np.lexsort((labels.goal_slot, anchors.stamp_ns[a])) if n else np.zeros(0, np.int64)
    a = a[order]
    goal_local = labels.traj[order, -1, :]
    goal_far = (
        np.stack(
            [to_local(anchors.pose[ai], labels.goal_xy[j]) for ai, j in zip(a, order, strict=True)]
        )
        if n
        else np.zeros((0, 2))
    )
    expert = np.full((n, labels.traj.shape[1], 2), np.nan)
    for row, ai in enumerate(a):
        if np.isfinite(anchors.expert[ai]).all():
            expert[row] = to_local(anchors.pose[ai], anchors.expert[ai])
    has_expert = np.asarray(np.isfinite(expert).all(axis=(1, 2)), dtype=bool)
    dt = anchors.expert_dt[a]
    sids = [
        f"{bag_id}:{int(anchors.frames[ai, 0]):06d}:{int(s)}"
        for ai, s in zip(a, labels.goal_slot[order], strict=True)
    ]
    h = labels.traj.shape[1]

    def fixed(values: np.ndarray, width: int, mask: np.ndarray | None = None) -> pa.Array:
        flat = pa.array(np.asarray(values, dtype=np.float32).reshape(-1))
        arr = pa.FixedSizeListArray.from_arrays(flat, width)
        if mask is None:
            return arr
        return pa.FixedSizeListArray.from_arrays(flat, width, mask=pa.array(~mask))

    schema = spec("labels").schema
    cols = {
        "sample_id": pa.array(sids, pa.string()),
        "bag_id": pa.array([bag_id] * n, pa.string()),
        "stamp_ns": pa.array(anchors.stamp_ns[a], pa.int64()),
        "split": pa.array([TEST if is_test[ai] else TRAIN for ai in a], pa.string()),
        "scan_indices": pa.FixedSizeListArray.from_arrays(
            pa.array(anchors.frames[a].astype(np.int32).reshape(-1)), anchors.frames.shape[1]
        ),
        "anchor_pose": pa.FixedSizeListArray.from_arrays(
            pa.array(anchors.pose[a].reshape(-1), pa.float64()), 3
        ),
        "vel_hist": fixed(anchors.vel_hist[a], anchors.vel_hist.shape[1] * 2),
        "goal_far": fixed(goal_far, 2),
        "goal_local": fixed(goal_local, 2),
        "traj_gt": fixed(labels.traj[order], 2 * h),
        "astar_length_m": pa.array(labels.astar_length_m[order].astype(np.float32)),
        "traj_expert": fixed(np.nan_to_num(expert), 2 * h, has_expert),
        "expert_dt": fixed(np.nan_to_num(dt), h, has_expert),
        "expert_jerk": pa.array(anchors.expert_jerk[a].astype(np.float32), from_pandas=True),
    }
    table = pa.table([cols[f.name].cast(f.type) for f in schema], schema=schema)
    return table.replace_schema_metadata(schema_metadata("labels", {INPUTS_KEY: digest}))
