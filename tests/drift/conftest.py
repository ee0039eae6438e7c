"""Fabricated shards (schema ``samples`` + meta files) for the drift tests.

Scenes are simple and seeded: the robot at the origin, a goal 6–14 m ahead, walls of
points along both sides, and in most scenes a post near the straight line to the goal;
the ground-truth path bends around the post with a lateral detour. Fixtures:

- ``tiny_dataset``: path to a dataset directory (train/test/challenge + meta);
- ``tiny_batch``: a collated batch of 8 train rows (the batch contract).

``write_dataset(root, ...)`` is importable for larger fabricated sets (bench, demos).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from schemas import schema_metadata, spec

if TYPE_CHECKING:
    from pathlib import Path

HORIZON = 16


def _resample(path: np.ndarray, m: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, s[-1], m + 1)[1:]
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], axis=1)


def _scene(rng: np.random.Generator, n_ground: int) -> dict[str, Any]:
    dist = rng.uniform(6.0, 14.0)
    ang = rng.uniform(-0.5, 0.5)
    goal = np.array([dist * np.cos(ang), dist * np.sin(ang)])
    u = goal / dist
    nrm = np.array([-u[1], u[0]])
    pts = []
    path = np.stack([np.zeros(2), goal])
    if rng.uniform() < 0.8:
        s_post = rng.uniform(0.35, 0.65) * dist
        lat = rng.uniform(-0.3, 0.3)
        post = u * s_post + nrm * lat
        side = -1.0 if lat > 0 else 1.0
        via = post + nrm * side * 1.0
        path = np.stack([np.zeros(2), u * (s_post - 2.0), via, u * (s_post + 2.0), goal])
        th = rng.uniform(0, 2 * np.pi, 120)
        z = rng.uniform(0.0, 1.2, 120)
        pts.append(np.stack([post[0] + 0.2 * np.cos(th), post[1] + 0.2 * np.sin(th), z], 1))
    for side in (-3.0, 3.0):
        s = rng.uniform(-2.0, dist + 2.0, 80)
        w = u[None] * s[:, None] + nrm[None] * side
        pts.append(np.concatenate([w, rng.uniform(0.0, 1.5, (80, 1))], 1))
    ground = rng.uniform(-15, 15, (n_ground, 2))
    pts.append(np.concatenate([ground, rng.normal(0.0, 0.02, (n_ground, 1))], 1))
    xyz = np.concatenate(pts).astype(np.float32)
    traj = _resample(path, HORIZON).astype(np.float32)
    vx = rng.uniform(0.5, 1.5)
    vel = np.stack([np.full(10, vx), rng.normal(0, 0.05, 10)], 1).astype(np.float32)
    return {"xyz": xyz, "traj": traj, "goal": traj[-1], "goal_far": goal * 1.5, "vel": vel}


def _stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def entry(a: np.ndarray) -> dict[str, Any]:
        return {
            "mean": a.mean(0).tolist(),
            "std": a.std(0).tolist(),
            "min": a.min(0).tolist(),
            "max": a.max(0).tolist(),
            "count": int(a.shape[0]),
        }

    return {
        "traj_gt": entry(np.concatenate([r["traj"] for r in rows])),
        "vel_hist": entry(np.concatenate([r["vel"] for r in rows])),
        "goal_local": entry(np.stack([r["goal"] for r in rows])),
        "goal_far": entry(np.stack([r["goal_far"] for r in rows])),
        "lidar_xyz": entry(np.concatenate([r["xyz"] for r in rows])),
    }


def _table(rows: list[dict[str, Any]], split: str) -> pa.Table:
    n = len(rows)
    lidar = [r["xyz"].reshape(-1) for r in rows]
    # the challenge subset is mined from test (drift-data filter-challenge): test's ids
    id_split = "test" if split == "challenge" else split
    cols: dict[str, Any] = {
        "sample_id": [f"{id_split}-{i:05d}" for i in range(n)],
        "bag_id": ["fab0000-sim"] * n,
        "stamp_ns": [1_000_000_000 + i * 333_333_333 for i in range(n)],
        "split": [split] * n,
        "lidar_xyz": lidar,
        "lidar_frame": [(np.arange(len(r["xyz"])) % 3).astype(np.uint8) for r in rows],
        "vel_hist": [r["vel"].reshape(-1) for r in rows],
        "goal_far": [r["goal_far"].astype(np.float32) for r in rows],
        "goal_local": [r["goal"] for r in rows],
        "traj_gt": [r["traj"].reshape(-1) for r in rows],
        "traj_expert": [None] * n,
        "expert_dt": [None] * n,
        "width_m": [6.0] * n,
        "clutter": [0.05] * n,
        "expert_jerk": [None] * n,
        "length_ratio": [None] * n,
        "challenge": [split == "challenge"] * n,
    }
    schema = spec("samples").schema
    table = pa.table({k: pa.array(v, type=schema.field(k).type) for k, v in cols.items()})
    return table.cast(schema).replace_schema_metadata(schema_metadata("samples"))


def write_dataset(
    root: Path,
    n_train: int = 48,
    n_test: int = 16,
    n_challenge: int = 8,
    seed: int = 0,
    n_ground: int = 60,
    shards_per_split: int = 2,
) -> Path:
    """Write a fabricated dataset directory and return it."""
    rng = np.random.default_rng(seed)
    counts = {"train": n_train, "test": n_test, "challenge": n_challenge}
    all_rows = {s: [_scene(rng, n_ground) for _ in range(n)] for s, n in counts.items()}
    # the challenge subset holds test samples, as the one filter-challenge mines
    all_rows["challenge"] = all_rows["test"][: min(n_challenge, n_test)]
    for split, rows in all_rows.items():
        table = _table(rows, split)
        (root / split).mkdir(parents=True, exist_ok=True)
        bounds = np.linspace(0, len(rows), shards_per_split + 1).astype(int)
        for k in range(shards_per_split):
            part = table.slice(bounds[k], bounds[k + 1] - bounds[k])
            pq.write_table(part, root / split / f"part-{k:05d}.parquet", compression="zstd")
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "stats.json").write_text(json.dumps(_stats(all_rows["train"])))
    info = {"schema_version": spec("samples").version, "counts": counts, "bag_ids": ["fab0000-sim"]}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return root


@pytest.fixture(scope="session", autouse=True)
def _one_thread() -> None:
    """One torch thread: the CI box has 2 shared cores, and OpenMP spin-waits under
    oversubscription made 2-thread runs many times slower than 1-thread runs."""
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fabricated shards directory: 48 train, 16 test, 8 challenge rows."""
    return write_dataset(tmp_path_factory.mktemp("tiny") / "dataset")


@pytest.fixture()
def tiny_batch(tiny_dataset: Path) -> dict[str, Any]:
    """8 train rows collated into the batch contract of ``drift.models.base``."""
    from drift.data import ShardDataset, collate

    ds = ShardDataset(tiny_dataset, "train")
    return collate([ds[i] for i in range(8)])
