from __future__ import annotations

import json
import shutil
from typing import TYPE_CHECKING

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from torch.utils.data import DataLoader

from drift.data import (
    DataConfig,
    Normalizer,
    ShardDataset,
    collate_with_ids,
    is_validation,
    load_stats,
    seed_worker,
)
from drift.errors import DataError, DataNotFoundError
from schemas import SchemaVersionError

if TYPE_CHECKING:
    from pathlib import Path


def test_rows_are_views_of_the_arrow_buffers(tiny_dataset: Path) -> None:
    ds = ShardDataset(tiny_dataset, "train", DataConfig(max_points=None, max_obstacles=None))
    row = ds[3]
    assert np.shares_memory(row["points"], ds.shards[0].xyz)
    assert row["points"].shape[1] == 3
    assert row["traj"].shape == (16, 2)
    assert row["vel_hist"].shape == (10, 2)
    np.testing.assert_allclose(row["goal"], row["traj"][-1])


def test_batch_contract(tiny_batch: dict[str, torch.Tensor]) -> None:
    b = tiny_batch
    n = b["points"].shape[1]
    assert b["points"].shape == (8, n, 3) and b["points_mask"].shape == (8, n)
    assert b["points_frame"].dtype == torch.int64
    assert b["vel_hist"].shape == (8, 10, 2) and b["traj"].shape == (8, 16, 2)
    assert b["goal"].shape == (8, 2) and b["goal_far"].shape == (8, 2)
    k = b["obstacles"].shape[1]
    assert b["obstacles_mask"].shape == (8, k)
    z = b["obstacles"][..., 2][b["obstacles_mask"]]
    # the band (0.2-1.5 m) is above the local ground, which in these scenes lies at z = 0
    # within the ground points' noise (sigma 2 cm)
    assert bool(((z >= 0.2 - 0.1) & (z <= 1.5 + 0.1)).all())
    # padding is masked out and zero
    assert float(b["points"][~b["points_mask"]].abs().sum()) == 0.0


def test_point_cap_is_deterministic(tiny_dataset: Path) -> None:
    cfg = DataConfig(max_points=50, max_obstacles=20)
    a = ShardDataset(tiny_dataset, "train", cfg)[5]
    b = ShardDataset(tiny_dataset, "train", cfg)[5]
    assert a["points"].shape == (50, 3) and a["obstacles"].shape == (20, 3)
    np.testing.assert_array_equal(a["points"], b["points"])
    full = ShardDataset(tiny_dataset, "train", DataConfig(max_points=None))[5]["points"]
    # the kept points are a subset of the cloud
    assert {tuple(p) for p in a["points"]} <= {tuple(p) for p in full}


def test_validation_split_is_disjoint_and_stable(tiny_dataset: Path) -> None:
    cfg = DataConfig(val_fraction=0.25)
    tr = set(ShardDataset(tiny_dataset, "train", cfg, part="train").sample_ids())
    va = set(ShardDataset(tiny_dataset, "train", cfg, part="val").sample_ids())
    assert tr and va and not tr & va
    assert tr | va == set(ShardDataset(tiny_dataset, "train").sample_ids())
    assert all(is_validation(s, 0.25) for s in va)


def test_workers_do_not_duplicate_rows(tiny_dataset: Path) -> None:
    ds = ShardDataset(tiny_dataset, "train")
    loader = DataLoader(
        ds,
        batch_size=5,
        shuffle=True,
        num_workers=2,
        collate_fn=collate_with_ids,
        worker_init_fn=seed_worker,
        generator=torch.Generator().manual_seed(0),
    )
    ids = [i for _, batch_ids in loader for i in batch_ids]
    assert sorted(ids) == sorted(ds.sample_ids())


def test_normalizer_round_trip(tiny_dataset: Path) -> None:
    norm = Normalizer.from_stats(load_stats(tiny_dataset))
    x = torch.randn(4, 16, 2) * 5
    torch.testing.assert_close(norm.traj_to_metres(norm.traj_to_norm(x)), x, rtol=1e-5, atol=1e-5)
    ds = ShardDataset(tiny_dataset, "train")
    traj = torch.from_numpy(np.stack([ds[i]["traj"] for i in range(len(ds))]))
    n = norm.traj_to_norm(traj)
    assert float(n.min()) >= -1.0 - 1e-5 and float(n.max()) <= 1.0 + 1e-5


def test_normalizer_rejects_bad_stats() -> None:
    with pytest.raises(DataError, match="traj_gt"):
        Normalizer.from_stats({"vel_hist": {"mean": [0, 0], "std": [1, 1]}})


def test_missing_inputs(tmp_path: Path, tiny_dataset: Path) -> None:
    with pytest.raises(DataNotFoundError, match="shards directory not found"):
        ShardDataset(tmp_path / "nope", "train")
    with pytest.raises(DataNotFoundError, match=r"no \*\.parquet shards"):
        ShardDataset(tmp_path, "train")
    with pytest.raises(DataError, match="unknown split"):
        ShardDataset(tiny_dataset, "val")
    with pytest.raises(DataNotFoundError, match=r"meta/stats\.json"):
        load_stats(tmp_path)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "stats.json").write_text("{nope")
    with pytest.raises(DataError, match="not valid JSON"):
        load_stats(tmp_path)
    with pytest.raises(DataError, match="unknown part"):
        ShardDataset(tiny_dataset, "train", part="everything")


def test_version_and_corruption_checks(tmp_path: Path, tiny_dataset: Path) -> None:
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    f = sorted((root / "test").glob("*.parquet"))[0]
    t = pq.read_table(f)
    meta = dict(t.schema.metadata)
    meta[b"schema_version"] = b"9.0"
    pq.write_table(t.replace_schema_metadata(meta), f)
    with pytest.raises(SchemaVersionError, match="incompatible"):
        ShardDataset(root, "test")
    f.write_bytes(b"not parquet")
    with pytest.raises(DataError, match="not a readable Parquet"):
        ShardDataset(root, "test")


def test_stats_nested_and_scalar_forms() -> None:
    stats = {
        "features": {
            "traj_gt": {"min": -2.0, "max": 10.0},
            "vel_hist": {"mean": [0.1] * 20, "std": [1.0] * 20},
        }
    }
    norm = Normalizer.from_stats(json.loads(json.dumps(stats)))
    assert norm.traj_lo.tolist() == [-2.0, -2.0] and norm.traj_hi.tolist() == [10.0, 10.0]
    assert norm.vel_mean.shape == (2,)


def test_train_and_val_parts_share_one_read_of_the_shards(tiny_dataset: Path) -> None:
    from drift.data import DataConfig, ShardDataset

    train = ShardDataset(tiny_dataset, "train", DataConfig(), part="train")
    val = ShardDataset(tiny_dataset, "train", DataConfig(), part="val", share=train)
    assert val.shards is train.shards
    assert not set(train.sample_ids()) & set(val.sample_ids())
    other = ShardDataset(tiny_dataset, "test", DataConfig(), share=train)
    assert other.shards is not train.shards
