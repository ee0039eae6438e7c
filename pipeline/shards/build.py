"""``drift-data shard``: labels + extract + poses + map -> the shards directory (DESIGN §3).

Bags are streamed one at a time in bag-id order, and each bag's scans are streamed
in file order with only the few scans that pending samples still need kept in
memory, so memory stays bounded by one bag's labels plus a handful of scans. Rows
are ordered by bag id, then anchor stamp, then sample id, so the same inputs give
the same rows and the same shard files. The whole directory is written into a
temp folder and swapped in at the end, meta files last.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.atomic import atomic_dir, params_hash, sha256_file
from pipeline.errors import InputNotFoundError, MissingDataError, PipelineError
from pipeline.geometry.transforms import se3, static_transform
from pipeline.grids.occupancy_map import OccupancyMap
from pipeline.io.extracted import SCANS, TF_STATIC, ExtractFolder
from pipeline.labelling.inputs import POSES, load_poses
from pipeline.labelling.labeller import LABELS, OCCUPANCY
from pipeline.shards.info import STAT_FEATURES, DatasetInfo, StatsAccumulator, save_stats
from pipeline.shards.layout import INFO_PATH, STATS_PATH, STATS_SPLIT, TEST, TRAIN
from pipeline.shards.lidar import merge_frames
from pipeline.shards.writer import ShardWriter
from schemas import check_version, spec

if TYPE_CHECKING:
    from collections.abc import Iterator

    from pipeline.mining.metrics import ChallengeThresholds
    from pipeline.shards.config import ShardConfig

BASE_FRAME = "base_link"
# rows converted to Arrow at a time
_BATCH_ROWS = 128
_MB = 1 << 20
#: bump when sharding logic changes what it writes, so re-runs do not skip stale shards
STAGE_VERSION = "1"


def label_bags(labels_root: Path) -> list[str]:
    """Bag ids under ``labels_root`` that have a labels.parquet (sorted)."""
    root = Path(labels_root)
    if not root.is_dir():
        raise InputNotFoundError(f"{root}: no such folder; run 'drift-data label' first")
    bags = sorted(p.name for p in root.iterdir() if (p / LABELS).is_file())
    if not bags:
        raise MissingDataError(
            f"{root}: holds no labels (no */{LABELS}); run 'drift-data label' first"
        )
    return bags


def inputs_hash(
    bags: list[str],
    labels_root: Path,
    extract_root: Path,
    register_root: Path,
    map_root: Path,
    params: dict[str, Any],
) -> str:
    """Hash of the params and every file the shards are made from."""
    h = hashlib.sha256(f"{STAGE_VERSION}:{params_hash(params)}".encode())
    for bag in bags:
        for path in (
            labels_root / bag / LABELS,
            extract_root / bag / SCANS,
            extract_root / bag / TF_STATIC,
            register_root / bag / POSES,
            map_root / bag / OCCUPANCY,
        ):
            h.update(f"{bag}/{path.name}".encode())
            h.update(sha256_file(path).encode() if path.is_file() else b"-")
    return h.hexdigest()[:16]


def _read_labels(path: Path) -> pa.Table:
    pf = pq.ParquetFile(path)
    check_version("labels", pf.schema_arrow.metadata, str(path))
    t = pf.read()
    order = pa.compute.sort_indices(
        t, sort_keys=[("stamp_ns", "ascending"), ("sample_id", "ascending")]
    )
    return t.take(order)


def _fixed(col: pa.ChunkedArray, width: int) -> np.ndarray:
    """(rows, width) float64 of a fixed-size list column, NaN rows where null."""
    arr = col.combine_chunks()
    n = len(arr)
    out = np.full((n, width), np.nan)
    valid = ~np.asarray(arr.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    if valid.any():
        flat = np.asarray(
            pa.compute.list_flatten(arr).to_numpy(zero_copy_only=False), dtype=np.float64
        )
        out[valid] = flat.reshape(-1, width)
    return out


def bag_rows(
    bag: str,
    labels_root: Path,
    extract_root: Path,
    register_root: Path,
    map_root: Path,
    cfg: ShardConfig,
    thresholds: ChallengeThresholds,
) -> Iterator[pa.Table]:
    """Sample rows of one bag, in order, as tables of up to ``_BATCH_ROWS`` rows."""
    from pipeline.mining.metrics import sample_metrics

    labels = _read_labels(labels_root / bag / LABELS)
    folder = ExtractFolder(extract_root / bag)
    where = str(folder.path)
    n_points = folder.scan_n_points
    if not (n_points > 0).any():
        raise MissingDataError(
            f"{where}: every scan is empty (no LiDAR points); nothing to shard: re-extract "
            "with the right '--lidar-topic TOPIC'"
        )
    poses = load_poses(register_root / bag, len(n_points))
    occ = OccupancyMap.load(map_root / bag / OCCUPANCY)
    tf = folder.tf_static()
    n = labels.num_rows
    frames = np.asarray(
        pa.compute.list_flatten(labels.column("scan_indices").combine_chunks()).to_numpy(),
        dtype=np.int64,
    ).reshape(n, -1)
    anchor_pose = _fixed(labels.column("anchor_pose"), 3)
    traj_gt = _fixed(labels.column("traj_gt"), 32).reshape(n, 16, 2)
    expert = _fixed(labels.column("traj_expert"), 32).reshape(n, 16, 2)
    expert_dt = _fixed(labels.column("expert_dt"), 16)
    driven_jerk = np.asarray(
        labels.column("expert_jerk").to_numpy(zero_copy_only=False), dtype=np.float64
    )
    needed = np.unique(frames)
    if (poses.row_of_scan[needed] < 0).any() or not poses.usable[poses.row_of_scan[needed]].all():
        raise MissingDataError(
            f"{register_root / bag / POSES}: a labelled scan has no usable pose; the labels "
            "are stale: re-run 'drift-data label --force'"
        )
    # scans stream in file order; a sample is ready once its newest frame has arrived
    ready_at = frames.max(axis=1)
    oldest_needed = np.minimum.accumulate(frames.min(axis=1)[::-1])[::-1]
    cache: dict[int, np.ndarray] = {}
    extrinsic: dict[str, np.ndarray] = {}
    cloud_of_anchor: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    rows: list[dict[str, Any]] = []
    nxt = 0
    needed_set = set(needed.tolist())
    for scan in folder.iter_scans():
        if scan.index in needed_set:
            if scan.frame_id not in extrinsic:
                extrinsic[scan.frame_id] = static_transform(
                    tf, BASE_FRAME, scan.frame_id or BASE_FRAME, where
                )
            r = poses.row_of_scan[scan.index]
            t_odom = se3(poses.xyz[r], poses.quat[r]) @ extrinsic[scan.frame_id]
            cache[scan.index] = (
                np.asarray(scan.xyz, dtype=np.float64) @ t_odom[:3, :3].T + t_odom[:3, 3]
            )
        while nxt < n and ready_at[nxt] <= scan.index:
            a = int(frames[nxt, 0])
            if a not in cloud_of_anchor:
                cloud_of_anchor.clear()
                r = poses.row_of_scan[a]
                cloud_of_anchor[a] = merge_frames(
                    [cache[int(f)] for f in frames[nxt]],
                    poses.xyz[r],
                    float(poses.yaw[r]),
                    cfg.crop_radius_m,
                    cfg.voxel_m,
                )
            xyz, fidx = cloud_of_anchor[a]
            has_expert = bool(np.isfinite(expert[nxt]).all())
            metrics = sample_metrics(
                occ,
                anchor_pose[nxt],
                traj_gt[nxt],
                expert[nxt] if has_expert else None,
                expert_dt[nxt] if has_expert else None,
                thresholds,
                driven_jerk=float(driven_jerk[nxt])
                if has_expert and np.isfinite(driven_jerk[nxt])
                else None,
            )
            rows.append(
                {
                    "i": nxt,
                    "lidar_xyz": xyz.reshape(-1),
                    "lidar_frame": fidx,
                    "has_expert": has_expert,
                    **metrics,
                }
            )
            nxt += 1
            if len(rows) >= _BATCH_ROWS:
                yield _rows_table(labels, rows)
                rows = []
            if nxt < n:
                for k in [k for k in cache if k < oldest_needed[nxt]]:
                    del cache[k]
        if nxt >= n:
            break
    if nxt < n:
        raise MissingDataError(
            f"{where}: {SCANS} lacks scans the labels use (up to index {int(ready_at[-1])}); "
            "the labels are stale: re-run 'drift-data label --force'"
        )
    if rows:
        yield _rows_table(labels, rows)


def _rows_table(labels: pa.Table, rows: list[dict[str, Any]]) -> pa.Table:
    idx = pa.array([r["i"] for r in rows], pa.int64())
    base = labels.take(idx)
    sch = spec("samples").schema
    lengths = np.array([len(r["lidar_frame"]) for r in rows], dtype=np.int64)
    xyz_off = np.concatenate([[0], np.cumsum(lengths * 3)])
    fr_off = np.concatenate([[0], np.cumsum(lengths)])
    xyz_values = np.concatenate([r["lidar_xyz"] for r in rows]).astype(np.float32)
    fr_values = np.concatenate([r["lidar_frame"] for r in rows]).astype(np.uint8)
    mask = pa.array([not r["has_expert"] for r in rows])

    def metric(name: str) -> pa.Array:
        return pa.array([r.get(name) for r in rows], pa.float32())

    def nullable_list(col: pa.ChunkedArray, width: int) -> pa.Array:
        arr = col.combine_chunks()
        flat = pa.compute.list_flatten(arr.fill_null(pa.scalar([0.0] * width, arr.type)))
        return pa.FixedSizeListArray.from_arrays(flat.cast(pa.float32()), width, mask=mask)

    cols: dict[str, Any] = {
        "sample_id": base.column("sample_id"),
        "bag_id": base.column("bag_id"),
        "stamp_ns": base.column("stamp_ns"),
        "split": base.column("split"),
        "lidar_xyz": pa.LargeListArray.from_arrays(
            pa.array(xyz_off, pa.int64()), pa.array(xyz_values)
        ),
        "lidar_frame": pa.LargeListArray.from_arrays(
            pa.array(fr_off, pa.int64()), pa.array(fr_values)
        ),
        "vel_hist": base.column("vel_hist"),
        "goal_far": base.column("goal_far"),
        "goal_local": base.column("goal_local"),
        "traj_gt": base.column("traj_gt"),
        "traj_expert": nullable_list(base.column("traj_expert"), 32),
        "expert_dt": nullable_list(base.column("expert_dt"), 16),
        "width_m": metric("width_m"),
        "clutter": metric("clutter"),
        "expert_jerk": metric("expert_jerk"),
        "length_ratio": metric("length_ratio"),
        "challenge": pa.array([bool(r["challenge"]) for r in rows], pa.bool_()),
    }
    out = []
    for f in sch:
        col = cols[f.name]
        chunked = col if isinstance(col, pa.ChunkedArray) else pa.chunked_array([col])
        out.append(chunked.cast(f.type))
    return pa.table(out, schema=sch)


def _accumulate(stats: StatsAccumulator, table: pa.Table) -> None:
    from pipeline.shards.reader import table_arrays

    arrays = table_arrays(table.select(list(STAT_FEATURES)))
    for name in STAT_FEATURES:
        value = arrays[name]
        if name == "lidar_xyz":
            value = np.concatenate(value) if value else np.zeros((0, 3))
        stats.update(name, np.asarray(value, dtype=np.float64))


def run_shard(
    labels_root: Path,
    extract_root: Path,
    register_root: Path,
    map_root: Path,
    out: Path,
    cfg: ShardConfig,
    thresholds: ChallengeThresholds,
    *,
    force: bool = False,
) -> tuple[DatasetInfo, bool]:
    """Build (or keep, when unchanged) the shards directory ``out``.

    Returns:
        The dataset info and whether the work was skipped because nothing changed.
    """
    bags = label_bags(labels_root)
    params = {"shard": asdict(cfg), "challenge": asdict(thresholds)}
    digest = inputs_hash(bags, labels_root, extract_root, register_root, map_root, params)
    info_path = Path(out) / INFO_PATH
    if not force and info_path.is_file():
        try:
            old: DatasetInfo | None = DatasetInfo.load(info_path)
        except PipelineError:
            old = None  # an unreadable or incompatible old info just means: rebuild
        if old is not None and old.inputs_hash == digest:
            return old, True
    max_bytes = int(cfg.max_shard_mb * _MB)
    with atomic_dir(Path(out)) as tmp:
        writers = {s: ShardWriter(tmp, s, max_bytes) for s in (TRAIN, TEST)}
        stats = StatsAccumulator(STAT_FEATURES)
        for bag in bags:
            for table in bag_rows(
                bag, labels_root, extract_root, register_root, map_root, cfg, thresholds
            ):
                for split, writer in writers.items():
                    part = table.filter(pa.compute.equal(table.column("split"), split))
                    if part.num_rows:
                        writer.add(part)
                        if split == STATS_SPLIT:
                            _accumulate(stats, part)
        for w in writers.values():
            w.close()
        info = DatasetInfo(
            schema_version=spec("samples").version,
            counts={s: w.rows for s, w in writers.items()},
            bag_ids=list(bags),
            params_hash=params_hash(params),
            inputs_hash=digest,
            shards={s: w.files for s, w in writers.items()},
            bytes={s: w.bytes for s, w in writers.items()},
        )
        save_stats(tmp / STATS_PATH, stats.result(), STATS_SPLIT)
        info.save(tmp / INFO_PATH)
    return info, False


def summary(info: DatasetInfo, skipped: bool) -> str:
    """One JSON line for stdout."""
    return json.dumps({"counts": info.counts, "shards": info.shards, "skipped_unchanged": skipped})
