"""``drift-data stats``: counts and distributions of a dataset, as a dict or a rich table."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.errors import MissingDataError, PipelineError
from pipeline.mining.metrics import METRICS
from pipeline.shards.adequacy import (
    ADEQUACY_KEY,
    AdequacyAccumulator,
    add_table,
    label_lookup,
)
from pipeline.shards.info import load_adequacy
from pipeline.shards.layout import ROW_GROUP_ROWS
from pipeline.tools import dataset as ds

if TYPE_CHECKING:
    from pathlib import Path

    from rich.console import Console

    from drift.metrics import MetricsConfig

PERCENTILES: tuple[int, ...] = (5, 25, 50, 75, 95)
# The columns a summary needs; the LiDAR lists are read only for their lengths.
_COLUMNS = ("bag_id", "goal_far", "goal_local", "lidar_frame", "challenge", *METRICS)
# What the adequacy figures read (the clouds too: the straight line is scored against them).
_ADEQUACY_COLUMNS = ("sample_id", "bag_id", "stamp_ns", "goal_local", "goal_far", "traj_gt",
                     "lidar_xyz")  # fmt: skip
# Figures that need the anchor poses (or A* lengths), which the shards may lack.
_POSE_FIELDS = ("places", "per_bag", "largest_bag", "distinct_goals_share")


def _distribution(values: np.ndarray) -> dict[str, Any]:
    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    out: dict[str, Any] = {"count": len(finite), "missing": int(len(v) - len(finite))}
    if len(finite):
        out["mean"] = float(finite.mean())
        out.update(
            {
                f"p{p}": float(q)
                for p, q in zip(PERCENTILES, np.percentile(finite, PERCENTILES), strict=True)
            }
        )
    return out


def dataset_stats(
    root: Path, labels: Path | None = None, metrics: MetricsConfig | None = None
) -> dict[str, Any]:
    """Counts per split and bag, distributions of metrics, goal distances and points, and
    the adequacy figures of every split (DESIGN §9), recomputed from the shards.

    Args:
        root: the dataset folder.
        labels: a ``labels/`` root giving each sample's anchor pose and A* length, where
            the shards lack them; without either, those figures are taken from
            ``meta/stats.json`` (when it holds the split with the same sample count).
        metrics: the metric constants the collisions are scored by.

    Returns:
        ``{"dataset", "splits": {split: {"count", "challenge", "per_bag": {bag: n},
        "distributions": {name: {count, missing, mean, p5..p95}}}}, "adequacy": record}``
        with the record laid out as in :mod:`pipeline.shards.adequacy`, plus ``notes`` and,
        per split, ``from_stats_json`` (the figures copied from ``meta/stats.json``).
    """
    root = ds.require_dataset(root)
    splits: dict[str, Any] = {}
    for split in ds.SPLITS:
        if not ds.split_files(root, split):
            continue
        t = ds.read_split(root, split, _COLUMNS)
        bags, counts = np.unique(
            np.asarray(t.column("bag_id").to_pylist(), dtype=str), return_counts=True
        )
        dists = {m: _distribution(ds.float_column(t, m)) for m in METRICS}
        for goal in ("goal_local", "goal_far"):
            dists[f"{goal}_dist_m"] = _distribution(
                np.linalg.norm(ds.fixed_column(t, goal, 2), axis=1)
            )
        points = pc.list_value_length(t.column("lidar_frame")).to_numpy(zero_copy_only=False)
        dists["points_per_sample"] = _distribution(points)
        splits[split] = {
            "count": t.num_rows,
            "challenge": int(
                np.asarray(t.column("challenge").to_numpy(zero_copy_only=False)).sum()
            ),
            "per_bag": {str(b): int(n) for b, n in zip(bags, counts, strict=True)},
            "distributions": dists,
        }
    if not splits:
        raise MissingDataError(
            f"{root}: no shards in any of {', '.join(ds.SPLITS)}; build it with 'drift-data shard'"
        )
    return {
        "dataset": str(root),
        "splits": splits,
        "adequacy": adequacy_stats(root, list(splits), labels, metrics),
    }


def adequacy_stats(
    root: Path,
    splits: list[str],
    labels: Path | None = None,
    metrics: MetricsConfig | None = None,
) -> dict[str, Any]:
    """The adequacy record of ``splits``, recomputed from the shards a row group at a time."""
    lookup = label_lookup(labels) if labels is not None else None
    acc = AdequacyAccumulator(metrics)
    for split in splits:
        for path in ds.split_files(root, split):
            ds.check_shard(path)
            pf = pq.ParquetFile(path)
            names = set(pf.schema_arrow.names)
            posed = all(c in names for c in ds.ANCHOR_COLUMNS)
            extra = list(ds.ANCHOR_COLUMNS) if posed else []
            for batch in pf.iter_batches(ROW_GROUP_ROWS, columns=[*_ADEQUACY_COLUMNS, *extra]):
                table = pa.Table.from_batches([batch])
                pose, astar = None, None
                if lookup is not None:
                    pose, astar = _from_labels(lookup, table)
                if posed and pose is None:
                    pose = np.stack([ds.float_column(table, c) for c in ds.ANCHOR_COLUMNS], axis=1)
                add_table(acc, split, table, anchor_pose=pose, astar_length_m=astar)
    record = acc.result(splits)
    notes: list[str] = []
    stored = _stored_splits(root)
    for split, entry in record["splits"].items():
        copied = _fill_from_stored(entry, stored.get(split))
        if copied:
            entry["from_stats_json"] = copied
        missing = [k for k in ("places", "path_length") if entry[k] is None]
        if missing:
            notes.append(
                f"{split}: {' and '.join(missing)} unknown (the shards carry no anchor poses "
                "or A* lengths); pass --labels LABELS_DIR"
            )
    record["notes"] = notes
    return record


def _from_labels(
    lookup: tuple[np.ndarray, np.ndarray, np.ndarray], table: pa.Table
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, 3) anchor poses and (rows,) A* lengths of ``table``'s rows (NaN if unlabelled)."""
    ids, poses, lengths = lookup
    sid = np.asarray(table.column("sample_id").to_pylist(), dtype=str)
    at = np.clip(np.searchsorted(ids, sid), 0, max(len(ids) - 1, 0))
    found = (ids[at] == sid) if len(ids) else np.zeros(len(sid), dtype=bool)
    pose = np.full((len(sid), 3), np.nan)
    astar = np.full(len(sid), np.nan)
    pose[found] = poses[at[found]]
    astar[found] = lengths[at[found]]
    return pose, astar


def _stored_splits(root: Path) -> dict[str, Any]:
    try:
        record = load_adequacy(root / ds.STATS_PATH)
    except PipelineError:
        return {}
    return dict((record or {}).get("splits") or {})


def _fill_from_stored(entry: dict[str, Any], stored: Any) -> list[str]:
    """Copy the pose- and length-bound figures the shards could not give; return their keys."""
    if not isinstance(stored, dict) or stored.get("samples") != entry["samples"]:
        return []
    keys = list(_POSE_FIELDS) if entry["places"] is None else []
    if entry["path_length"] is None:
        keys.append("path_length")
    keys = [k for k in keys if stored.get(k) is not None]
    for k in keys:
        entry[k] = stored[k]
    return [f"{ADEQUACY_KEY}.{k}" for k in keys]


def print_stats(stats: dict[str, Any], console: Console) -> None:
    """Render :func:`dataset_stats` as rich tables."""
    from rich.table import Table

    counts = Table(title=f"{stats['dataset']}: samples")
    counts.add_column("split")
    counts.add_column("bag")
    counts.add_column("samples", justify="right")
    counts.add_column("challenge flag", justify="right")
    for split, s in stats["splits"].items():
        counts.add_row(split, "all", str(s["count"]), str(s["challenge"]))
        for bag, n in s["per_bag"].items():
            counts.add_row("", bag, str(n), "")
    console.print(counts)
    for split, s in stats["splits"].items():
        table = Table(title=f"{split}: distributions")
        table.add_column("quantity")
        for col in ("count", "missing", "mean", *(f"p{p}" for p in PERCENTILES)):
            table.add_column(col, justify="right")
        for name, d in s["distributions"].items():
            cells = [str(d["count"]), str(d["missing"])]
            cells += [
                f"{d[k]:.3g}" if k in d else "-" for k in ("mean", *(f"p{p}" for p in PERCENTILES))
            ]
            table.add_row(name, *cells)
        console.print(table)
    if "adequacy" in stats:
        print_adequacy(stats["adequacy"], console)


def _pct(x: Any) -> str:
    return "-" if x is None else f"{100 * float(x):.1f} %"


def _num(x: Any, fmt: str = "{:.3g}") -> str:
    return "-" if x is None else fmt.format(x)


def print_adequacy(record: dict[str, Any], console: Console) -> None:
    """Render the adequacy record of :func:`adequacy_stats` as a rich table."""
    from rich.table import Table

    table = Table(title="can it compare planners? (DESIGN §9)")
    table.add_column("split")
    for col in ("samples", "anchors", "places", "bags", "largest bag (places)", "goals ahead"):
        table.add_column(col, justify="right")
    for col in ("distinct goals", "line hits", "GT PCR / ISR / FDE"):
        table.add_column(col, justify="right")
    for split, e in record["splits"].items():
        top = e["largest_bag"] or {}
        gt = e["ground_truth"] or {}
        line = e["line"]
        table.add_row(
            split,
            str(e["samples"]),
            str(e["anchors"]),
            _num(e["places"], "{}"),
            str(e["bags"]),
            _pct(top.get("places_share", top.get("samples_share"))),
            _pct(e["goal_bearing"]["ahead_share"]),
            _pct(e["distinct_goals_share"]),
            f"{line['hits']} ({_pct(line['hit_rate'])})",
            f"{_num(gt.get('PCR'))} / {_num(gt.get('ISR'))} / {_num(gt.get('FDE'))}",
        )
    console.print(table)
    for split, e in record["splits"].items():
        b = e["goal_bearing"]
        console.print(
            f"{split}: goal bearing per {b['bin_deg']} deg from {b['edges_deg'][0]}: {b['counts']}"
        )
        p = e["path_length"]
        if p is not None:
            console.print(
                f"{split}: A* length per {p['edges_m'][1] - p['edges_m'][0]} m from 0 "
                f"(last {p['edges_m'][-1]}+): {p['counts']}, {p['missing']} unknown"
            )
    for note in record.get("notes", []):
        console.print(f"note: {note}")
