"""A small fabricated dataset (samples schema + meta files) with known metric values.

Train anchors lie in the 50 m blocks x in [0, 50), test anchors in x in [100, 150), so
the split is spatially disjoint; labels are straight 14.4 m paths of 16 waypoints.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.shards.info import STAT_FEATURES, DatasetInfo
from schemas import schema_metadata, spec

if TYPE_CHECKING:
    from pathlib import Path

N_TRAIN = 24
N_TEST = 30
BAGS = ("bag0000-a", "bag0001-b")


def metric_pattern(i: int) -> dict[str, float | None]:
    """The challenge metrics of row ``i``: each criterion fires on a known pattern."""
    has_expert = i % 7 != 6
    return {
        "width_m": 1.5 if i % 4 == 0 else 3.0,
        "clutter": 0.30 if i % 3 == 0 else 0.05,
        "expert_jerk": (8.0 if i % 5 == 0 else 1.0) if has_expert else None,
        "length_ratio": (2.0 if i % 2 == 0 else 1.1) if has_expert else None,
    }


def _row(split: str, i: int, rng: np.random.Generator) -> dict[str, Any]:
    base_x = 5.0 if split == "train" else 105.0
    heading = 0.05 * (i % 5)
    s = np.arange(1, 17) * 0.9
    gt = np.stack([s * np.cos(heading), s * np.sin(heading)], axis=1)
    m = metric_pattern(i)
    has_expert = m["expert_jerk"] is not None
    expert = gt + np.stack([np.zeros(16), 0.02 * np.sin(s)], axis=1) if has_expert else None
    n = 30 + i
    xyz = rng.uniform(-25.0, 25.0, size=(n, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(0.0, 2.0, size=n)
    return {
        "sample_id": f"{BAGS[i % 2]}-{split}-{i:05d}",
        "bag_id": BAGS[i % 2],
        "stamp_ns": int(1_000_000_000 + i * 333_333_333),
        "split": split,
        "lidar_xyz": xyz.ravel().tolist(),
        "lidar_frame": (np.arange(n) % 3).tolist(),
        "vel_hist": rng.normal(0.5, 0.2, size=20).astype(np.float32).tolist(),
        "goal_far": [55.0 * np.cos(heading), 55.0 * np.sin(heading)],
        "goal_local": gt[-1].tolist(),
        "traj_gt": gt.ravel().tolist(),
        "traj_expert": expert.ravel().tolist() if expert is not None else None,
        "expert_dt": (s / 1.2).tolist() if has_expert else None,
        **m,
        "challenge": bool(
            (m["width_m"] or 99) < 2.0
            or (m["clutter"] or 0) > 0.15
            or (m["expert_jerk"] or 0) > 5.0
            or (m["length_ratio"] or 0) > 1.5
        ),
        "anchor_x": base_x + (i % 8) * 5.0,
        "anchor_y": 5.0 + (i // 8) * 5.0,
        "anchor_yaw": 0.0,
    }


def samples_schema() -> pa.Schema:
    """The samples schema plus the anchor pose columns."""
    schema = spec("samples").schema
    for c in ("anchor_x", "anchor_y", "anchor_yaw"):
        if c not in schema.names:
            schema = schema.append(pa.field(c, pa.float64()))
    return schema


def rows_table(rows: list[dict[str, Any]]) -> pa.Table:
    table = pa.Table.from_pylist(rows, schema=samples_schema())
    return table.replace_schema_metadata(schema_metadata("samples"))


def feature_stats(table: pa.Table) -> dict[str, Any]:
    """stats.json of ``table``: per-channel mean/std/min/max and count, by plain numpy."""
    out: dict[str, Any] = {"_split": "train"}
    for name, c in STAT_FEATURES.items():
        values = [v for v in table.column(name).to_pylist() if v is not None]
        x = np.concatenate([np.ravel(v) for v in values]).astype(np.float64).reshape(-1, c)
        out[name] = {
            "mean": x.mean(axis=0).tolist(),
            "std": x.std(axis=0).tolist(),
            "min": x.min(axis=0).tolist(),
            "max": x.max(axis=0).tolist(),
            "count": len(x),
        }
    return out


def build_dataset(root: Path, n_train: int = N_TRAIN, n_test: int = N_TEST, seed: int = 0) -> Path:
    """Write ``root/{train,test}/part-00000.parquet`` and ``root/meta/{info,stats}.json``."""
    rng = np.random.default_rng(seed)
    tables = {
        "train": rows_table([_row("train", i, rng) for i in range(n_train)]),
        "test": rows_table([_row("test", i, rng) for i in range(n_test)]),
    }
    for split, table in tables.items():
        (root / split).mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / split / "part-00000.parquet", compression="zstd")
    (root / "meta").mkdir(parents=True, exist_ok=True)
    info = DatasetInfo(
        schema_version=spec("samples").version,
        counts={k: t.num_rows for k, t in tables.items()},
        bag_ids=list(BAGS),
        params_hash="0123456789abcdef",
        shards={k: [f"{k}/part-00000.parquet"] for k in tables},
        bytes={k: (root / k / "part-00000.parquet").stat().st_size for k in tables},
    )
    (root / "meta" / "info.json").write_text(json.dumps(info.to_dict(), indent=2))
    (root / "meta" / "stats.json").write_text(json.dumps(feature_stats(tables["train"]), indent=2))
    return root


def refresh_bytes(root: Path) -> None:
    """Record the current shard sizes in info.json, as a rebuild would."""
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info["bytes"] = {
        split: sum(p.stat().st_size for p in (root / split).glob("part-*.parquet"))
        for split in info["bytes"]
    }
    path.write_text(json.dumps(info, indent=2))


def metric_columns(root: Path) -> dict[str, np.ndarray]:
    """The test split's metric columns read straight from the shard (NaN for null)."""
    t = pq.read_table(root / "test" / "part-00000.parquet")
    return {
        m: np.asarray(t.column(m).to_numpy(zero_copy_only=False), dtype=np.float64)
        for m in ("width_m", "clutter", "expert_jerk", "length_ratio")
    }
