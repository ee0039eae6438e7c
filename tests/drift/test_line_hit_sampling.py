"""Line-hit oversampling: the weighted global batches and the per-row weights."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import pytest

from drift import metrics as M
from drift.data import DataConfig, ShardDataset
from drift.distributed import GlobalBatchSampler
from drift.errors import DataError
from drift.train import line_hit_weights

if TYPE_CHECKING:
    from pathlib import Path


def test_weighted_epochs_draw_the_asked_share_the_same_on_every_rank() -> None:
    n, hits = 1000, np.arange(1000) < 200  # a fifth of the rows are "hits"
    w = np.where(hits, 0.8 / 0.2, 0.2 / 0.8)
    one = GlobalBatchSampler(n, 40, seed=3, weights=w)
    rows = [r for batch in one for r, _ in batch]
    assert len(rows) == 1000
    assert 0.74 < hits[rows].mean() < 0.86
    # a row drawn twice gets two keys, so two different augmentations
    keys = [k for batch in GlobalBatchSampler(n, 40, seed=3, weights=w) for _, k in batch]
    assert len(set(keys)) == len(keys)
    # the two ranks' shares of each global batch are the single process's batch
    ranks = [GlobalBatchSampler(n, 40, seed=3, weights=w, rank=r, world=2) for r in (0, 1)]
    single = list(GlobalBatchSampler(n, 40, seed=3, weights=w))
    for b, (a, c) in enumerate(zip(*ranks, strict=True)):
        assert a + c == single[b]
    # the next epoch draws again; an unweighted sampler still permutes
    assert list(one) != [list(x) for x in single]
    plain = [r for batch in GlobalBatchSampler(n, 40, seed=3) for r, _ in batch]
    assert sorted(plain) == list(range(n))
    with pytest.raises(ValueError, match="weights"):
        GlobalBatchSampler(n, 40, seed=3, weights=np.zeros(n))


def test_line_hit_weights_mark_the_rows_whose_line_collides(tiny_dataset: Path) -> None:
    cfg = DataConfig()
    ds = ShardDataset(tiny_dataset, "train", cfg)
    mcfg = M.MetricsConfig()
    w = line_hit_weights(ds, 0.75, mcfg)
    assert w is not None and w.shape == (len(ds),)
    rows = [ds[i] for i in range(len(ds))]
    goal = np.stack([r["goal"] for r in rows])
    hit = M.collisions(M.straight_line(goal), [r["obstacles"] for r in rows], 0.3)
    assert 0 < hit.sum() < len(hit)
    assert np.isclose(w[hit].sum() / w.sum(), 0.75)
    assert line_hit_weights(ds, None, mcfg) is None
    with pytest.raises(DataError, match="line_hit_share"):
        line_hit_weights(ds, 1.5, mcfg)
    # augmentation turns scene and goal together: the same rows are hits
    aug = ShardDataset(tiny_dataset, "train", dataclasses.replace(cfg, augment=True), part="train")
    plain = ShardDataset(tiny_dataset, "train", cfg, part="train")
    w_aug, w_plain = line_hit_weights(aug, 0.75, mcfg), line_hit_weights(plain, 0.75, mcfg)
    assert w_aug is not None and w_plain is not None
    np.testing.assert_allclose(w_aug, w_plain)
