"""``drift-data stats``: counts and distributions of a dataset, as a dict or a rich table."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.compute as pc

from pipeline.errors import MissingDataError
from pipeline.mining.metrics import METRICS
from pipeline.tools import dataset as ds

if TYPE_CHECKING:
    from pathlib import Path

    from rich.console import Console

PERCENTILES: tuple[int, ...] = (5, 25, 50, 75, 95)
# The columns a summary needs; the LiDAR lists are read only for their lengths.
_COLUMNS = ("bag_id", "goal_far", "goal_local", "lidar_frame", "challenge", *METRICS)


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


def dataset_stats(root: Path) -> dict[str, Any]:
    """Counts per split and bag, and distributions of metrics, goal distances and points.

    Returns:
        ``{"dataset", "splits": {split: {"count", "challenge", "per_bag": {bag: n},
        "distributions": {name: {count, missing, mean, p5..p95}}}}}``.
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
    return {"dataset": str(root), "splits": splits}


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
