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
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.atomic import atomic_dir, params_hash, sha256_file
from pipeline.errors import InputNotFoundError, MissingDataError, PipelineError
from pipeline.executor import ExecutorConfig, Task, run_tasks
from pipeline.geometry.obstacles import Clearance, ObstacleBand, obstacle_mask, path_hits
from pipeline.grids.occupancy_map import OccupancyMap
from pipeline.io.extracted import SCANS, TF_STATIC, ExtractFolder
from pipeline.labelling.clouds import iter_sample_clouds
from pipeline.labelling.inputs import POSES, load_poses
from pipeline.labelling.labeller import LABELS, OCCUPANCY
from pipeline.shards.adequacy import ADEQUACY_KEY, AdequacyAccumulator
from pipeline.shards.info import STAT_FEATURES, DatasetInfo, StatsAccumulator, save_stats
from pipeline.shards.layout import INFO_PATH, STATS_PATH, STATS_SPLIT, TEST, TRAIN
from pipeline.shards.writer import ShardWriter
from schemas import check_version, spec

if TYPE_CHECKING:
    from collections.abc import Iterator

    from drift.metrics import MetricsConfig
    from pipeline.mining.metrics import ChallengeThresholds
    from pipeline.shards.config import ShardConfig

# the Ray executor's per-bag row files, inside the shards' temp folder
_PARTS = ".parts"
_EMPTY = pa.schema([])
#: what one bag's sharding declares to Ray (one bag's labels plus a few scans)
SHARD_MEMORY_GB = 2.0
# rows converted to Arrow at a time
_BATCH_ROWS = 128
_MB = 1 << 20
#: bump when sharding logic changes what it writes, so re-runs do not skip stale shards
STAGE_VERSION = "3"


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
    check: Clearance | None = None,
    dropped: Counter[str] | None = None,
    adequacy: AdequacyAccumulator | None = None,
) -> Iterator[pa.Table]:
    """Sample rows of one bag, in order, as tables of up to ``_BATCH_ROWS`` rows.

    With ``check``, a label whose path (origin prepended) collides with the obstacle
    points of its own sample cloud, by the metric's test, is left out and counted per
    split in ``dropped``: the ground truth must score PCR 0 (DESIGN §6). With
    ``adequacy``, every kept sample is scored there (straight line and ground truth
    against its cloud's obstacle points) while its cloud is in memory (DESIGN §9).
    """
    dropped = dropped if dropped is not None else Counter()
    from pipeline.mining.metrics import anchor_metrics, sample_metrics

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
    split = labels.column("split").to_numpy(zero_copy_only=False)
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
    if adequacy is not None:
        stamps = np.asarray(labels.column("stamp_ns").to_numpy(zero_copy_only=False), np.int64)
        goal_local = _fixed(labels.column("goal_local"), 2)
        goal_far = _fixed(labels.column("goal_far"), 2)
        astar = np.asarray(
            labels.column("astar_length_m").to_numpy(zero_copy_only=False), dtype=np.float64
        )
    needed = np.unique(frames)
    if (poses.row_of_scan[needed] < 0).any() or not poses.usable[poses.row_of_scan[needed]].all():
        raise MissingDataError(
            f"{register_root / bag / POSES}: a labelled scan has no usable pose; the labels "
            "are stale: re-run 'drift-data label --force'"
        )
    rows: list[dict[str, Any]] = []
    # the obstacle points of the current anchor's cloud, per band (every goal shares them)
    obstacles: dict[ObstacleBand, np.ndarray] = {}
    obstacles_of = -1
    shared: dict[tuple[int, bytes], dict[str, float | None]] = {}
    for i, xyz, fidx in iter_sample_clouds(folder, poses, frames, cfg.crop_radius_m, cfg.voxel_m):
        if obstacles_of != int(frames[i, 0]):
            obstacles.clear()
            obstacles_of = int(frames[i, 0])
        bands = [c.band for c in (check, adequacy) if c is not None]
        for band in bands:
            if band not in obstacles:
                obstacles[band] = xyz[obstacle_mask(xyz, band)]
        if check is not None:
            path = np.vstack([np.zeros((1, 2)), traj_gt[i]])
            hits = obstacles[check.band][:, :2]
            if path_hits(path, hits, check.collision_radius, check.densify_m):
                dropped[str(split[i])] += 1
                continue
        if adequacy is not None:
            adequacy.add(
                str(split[i]),
                bag,
                int(stamps[i]),
                goal_local[i],
                traj_gt[i],
                obstacles[adequacy.band],
                anchor_pose=anchor_pose[i],
                goal_far=goal_far[i],
                astar_length_m=float(astar[i]),
            )
        has_expert = bool(np.isfinite(expert[i]).all())
        # every goal of an anchor shares its clutter and length ratio (one A* per anchor)
        key = (int(frames[i, 0]), expert[i].tobytes())
        if key not in shared:
            shared.clear()
            shared[key] = anchor_metrics(
                occ, anchor_pose[i], expert[i] if has_expert else None, thresholds
            )
        metrics = sample_metrics(
            occ,
            anchor_pose[i],
            traj_gt[i],
            expert[i] if has_expert else None,
            expert_dt[i] if has_expert else None,
            thresholds,
            driven_jerk=float(driven_jerk[i])
            if has_expert and np.isfinite(driven_jerk[i])
            else None,
            per_anchor=shared[key],
        )
        rows.append(
            {
                "i": i,
                "lidar_xyz": xyz.reshape(-1),
                "lidar_frame": fidx,
                "has_expert": has_expert,
                **metrics,
            }
        )
        if len(rows) >= _BATCH_ROWS:
            yield _rows_table(labels, rows)
            rows = []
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


def bag_part(
    bag: str,
    labels_root: Path,
    extract_root: Path,
    register_root: Path,
    map_root: Path,
    cfg: ShardConfig,
    thresholds: ChallengeThresholds,
    check: Clearance | None,
    metrics: MetricsConfig,
    parts: Path,
) -> tuple[Path, Counter[str], AdequacyAccumulator]:
    """One bag's rows (:func:`bag_rows`) into ``parts/<bag>.arrow``, for a Ray task.

    Returns the part's path, the labels dropped per split and the bag's adequacy rows; the
    driver writes the parts into the shards in bag order (:func:`_read_part`), so the
    shards are the bytes that the local executor writes.
    """
    dropped: Counter[str] = Counter()
    adequacy = AdequacyAccumulator(metrics)
    path = parts / f"{bag}.arrow"
    writer: pa.ipc.RecordBatchFileWriter | None = None
    sizes: list[int] = []
    rows = bag_rows(
        bag, labels_root, extract_root, register_root, map_root, cfg, thresholds, check,
        dropped, adequacy,
    )  # fmt: skip
    for table in rows:
        if writer is None:
            writer = pa.ipc.new_file(path, table.schema)
        batches = table.to_batches()
        sizes.append(len(batches))
        for b in batches:
            writer.write_batch(b)
    if writer is None:
        pa.ipc.new_file(path, _EMPTY).close()
    else:
        writer.close()
    path.with_suffix(".json").write_text(json.dumps(sizes))
    return path, dropped, adequacy


def _read_part(path: Path) -> Iterator[pa.Table]:
    """The tables :func:`bag_part` wrote, one by one, chunked as they were yielded."""
    sizes = json.loads(path.with_suffix(".json").read_text())
    path.with_suffix(".json").unlink()
    with pa.memory_map(str(path)) as source:
        reader = pa.ipc.open_file(source)
        k = 0
        for n in sizes:
            batches = [reader.get_batch(k + j) for j in range(n)]
            k += n
            yield pa.Table.from_batches(batches)


def run_shard(
    labels_root: Path,
    extract_root: Path,
    register_root: Path,
    map_root: Path,
    out: Path,
    cfg: ShardConfig,
    thresholds: ChallengeThresholds,
    *,
    check: Clearance | None = None,
    metrics: MetricsConfig | None = None,
    force: bool = False,
    executor: ExecutorConfig | None = None,
) -> tuple[DatasetInfo, bool]:
    """Build (or keep, when unchanged) the shards directory ``out``.

    ``meta/stats.json`` also gets the adequacy figures of each split (DESIGN §9,
    :mod:`pipeline.shards.adequacy`), scored with ``metrics`` (default constants if None).

    Returns:
        The dataset info and whether the work was skipped because nothing changed.
    """
    bags = label_bags(labels_root)
    params: dict[str, Any] = {"shard": asdict(cfg), "challenge": asdict(thresholds)}
    if check is not None:
        params["check"] = asdict(check)
    adequacy = AdequacyAccumulator(metrics)
    params["adequacy_metrics"] = asdict(adequacy.metrics)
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
        dropped: Counter[str] = Counter()

        def consume(tables: Iterator[pa.Table]) -> None:
            for table in tables:
                for split, writer in writers.items():
                    part = table.filter(pa.compute.equal(table.column("split"), split))
                    if part.num_rows:
                        writer.add(part)
                        if split == STATS_SPLIT:
                            _accumulate(stats, part)

        roots = (labels_root, extract_root, register_root, map_root)
        ex = executor if executor is not None else ExecutorConfig()
        if ex.backend == "local":
            for bag in bags:
                consume(bag_rows(bag, *roots, cfg, thresholds, check, dropped, adequacy))
        else:
            parts = tmp / _PARTS
            parts.mkdir()
            tasks = [
                Task(
                    bag,
                    bag_part,
                    (bag, *roots, cfg, thresholds, check, adequacy.metrics, parts.absolute()),
                    memory_gb=SHARD_MEMORY_GB,
                )
                for bag in bags
            ]
            # the bags' rows are written in bag order, whatever order the tasks end in
            for result in run_tasks(tasks, ex, description="shard"):
                path, counts, bag_adequacy = result
                dropped.update(counts)
                adequacy.merge(bag_adequacy)
                consume(_read_part(path))
                path.unlink()
            parts.rmdir()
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
            labels_dropped={s: int(dropped.get(s, 0)) for s in (TRAIN, TEST)},
        )
        save_stats(
            tmp / STATS_PATH,
            stats.result(),
            STATS_SPLIT,
            extra={ADEQUACY_KEY: adequacy.result((TRAIN, TEST))},
        )
        info.save(tmp / INFO_PATH)
    return info, False


def summary(info: DatasetInfo, skipped: bool) -> str:
    """One JSON line for stdout."""
    return json.dumps(
        {
            "counts": info.counts,
            "labels_dropped": info.labels_dropped,
            "shards": info.shards,
            "skipped_unchanged": skipped,
        }
    )
