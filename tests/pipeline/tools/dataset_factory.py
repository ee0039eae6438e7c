"""A small fabricated dataset (samples schema + meta files) with known metric values.

Train anchors lie in the 50 m blocks x in [0, 50), test anchors in x in [100, 150), so
the split is spatially disjoint; labels are 14.4 m paths of 16 waypoints, straight except
on the line-hit rows (``i % 3 == 1``): there a post stands on the straight line to the
goal and the label bends 1 m around it. The background points lie within 0.15 m of the
ground, so they are never obstacles. Every anchor is its own 1 m place.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.shards.adequacy import ADEQUACY_KEY, AdequacyAccumulator, add_table
from pipeline.shards.info import STAT_FEATURES, DatasetInfo
from schemas import schema_metadata, spec

if TYPE_CHECKING:
    from pathlib import Path

N_TRAIN = 24
N_TEST = 30
BAGS = ("bag0000-a", "bag0001-b")
POST_ALONG_M = 7.2  # the post's distance along the straight line
BUMP_M = 1.0  # how far the bent label passes beside it


def line_hit(i: int) -> bool:
    """Whether row ``i``'s straight line to its goal runs into a post."""
    return i % 3 == 1


def astar_length(split: str, i: int) -> float:
    """The A* length the labels of :func:`write_labels` give row ``i``."""
    return (20.0 if split == "test" else 5.0) + i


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
    side = BUMP_M * np.sin(np.pi * np.arange(1, 17) / 16) if line_hit(i) else np.zeros(16)
    c, si = np.cos(heading), np.sin(heading)
    gt = np.stack([s * c - side * si, s * si + side * c], axis=1)
    m = metric_pattern(i)
    has_expert = m["expert_jerk"] is not None
    expert = gt + np.stack([np.zeros(16), 0.02 * np.sin(s)], axis=1) if has_expert else None
    n = 30 + i
    xyz = rng.uniform(-25.0, 25.0, size=(n, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(0.0, 0.15, size=n)
    if line_hit(i):
        post = POST_ALONG_M * np.array([c, si])
        xyz[:5, :2] = post
        xyz[:5, 2] = np.linspace(0.4, 1.2, 5)
        xyz[5] = [post[0] + 0.5, post[1], 0.0]  # the ground beside it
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
    stats = {**feature_stats(tables["train"]), ADEQUACY_KEY: adequacy_record(tables)}
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=2))
    return root


def adequacy_record(tables: dict[str, pa.Table]) -> dict[str, Any]:
    """The ``_adequacy`` record the shard stage would write (no A* lengths: none here)."""
    acc = AdequacyAccumulator()
    for split, table in tables.items():
        pose = np.stack(
            [
                np.asarray(table.column(c).to_pylist())
                for c in ("anchor_x", "anchor_y", "anchor_yaw")
            ],
            axis=1,
        )
        add_table(acc, split, table, anchor_pose=pose)
    return acc.result(list(tables))


def write_labels(dataset: Path, labels: Path) -> None:
    """``labels/<bag>/labels.parquet`` with each sample's anchor pose and A* length."""
    rows: dict[str, list[dict[str, Any]]] = {b: [] for b in BAGS}
    for split in ("train", "test"):
        t = pq.read_table(dataset / split / "part-00000.parquet")
        for i, r in enumerate(t.to_pylist()):
            rows[r["bag_id"]].append(
                {
                    "sample_id": r["sample_id"],
                    "bag_id": r["bag_id"],
                    "stamp_ns": r["stamp_ns"],
                    "split": split,
                    "anchor_pose": [r["anchor_x"], r["anchor_y"], r["anchor_yaw"]],
                    "astar_length_m": astar_length(split, i),
                }
            )
    for bag, bag_rows in rows.items():
        table = pa.Table.from_pylist(bag_rows, schema=spec("labels").schema)
        (labels / bag).mkdir(parents=True, exist_ok=True)
        pq.write_table(
            table.replace_schema_metadata(schema_metadata("labels")),
            labels / bag / "labels.parquet",
        )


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
