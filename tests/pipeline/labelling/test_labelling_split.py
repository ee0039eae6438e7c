"""The spatial split: every bag feeds test at about ``test_fraction`` of its anchors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.labelling.config import SplitConfig
from pipeline.labelling.split import BlockSplit, block_keys


def drive(points: list[tuple[float, float]], step_m: float = 0.3) -> np.ndarray:
    """(K, 2) anchors every ``step_m`` along the polyline ``points``."""
    out = []
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        n = max(1, int(np.hypot(x1 - x0, y1 - y0) / step_m))
        t = np.arange(n) / n
        out.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    return np.concatenate(out)


# two synthetic bags of different length and shape, each in its own odom frame
BAGS = {
    "long": drive([(0.0, 0.0), (600.0, 0.0), (600.0, 150.0)]),
    "loop": drive([(0.0, 0.0), (120.0, 0.0), (120.0, 90.0), (0.0, 90.0), (0.0, 5.0)]),
}


def largest_block_share(xy: np.ndarray, block_m: float) -> float:
    _, counts = np.unique(block_keys(xy, block_m), axis=0, return_counts=True)
    return float(counts.max() / counts.sum())


@pytest.mark.parametrize("seed", [0, 1, 2, 7])
@pytest.mark.parametrize("fraction", [0.2, 0.3])
def test_each_bag_holds_about_test_fraction_of_its_anchors(seed: int, fraction: float) -> None:
    cfg = SplitConfig(block_m=25.0, test_fraction=fraction, seed=seed)
    for name, xy in BAGS.items():
        split = BlockSplit.for_anchors(xy, cfg)
        share = split.test_share(xy)
        # the walk adds a block when that moves the share closer: it ends within half of
        # one block's share of the target
        slack = 0.5 * largest_block_share(xy, cfg.block_m) + 1e-9
        assert abs(share - fraction) <= slack, (name, seed, share)
        assert 0 < share < 1


def test_the_split_is_deterministic_and_by_whole_blocks() -> None:
    cfg = SplitConfig(block_m=25.0, test_fraction=0.2, seed=3)
    xy = BAGS["long"]
    a, b = BlockSplit.for_anchors(xy, cfg), BlockSplit.for_anchors(xy.copy(), cfg)
    assert a.test_blocks == b.test_blocks and a.test_blocks
    keys = block_keys(xy, cfg.block_m)
    flags = a.is_test(xy)
    for key in {tuple(k) for k in keys}:
        inside = (keys == key).all(axis=1)
        assert flags[inside].all() or not flags[inside].any()  # a block is test or train


def test_a_block_holding_most_of_a_drive_stays_train() -> None:
    # 90 % of the anchors in one block, 10 % in another: only the small one can be test
    xy = np.concatenate([np.full((90, 2), 10.0), np.full((10, 2), 60.0)])
    for seed in range(5):
        split = BlockSplit.for_anchors(xy, SplitConfig(block_m=50.0, test_fraction=0.2, seed=seed))
        assert split.test_blocks == {(1, 1)}, seed


def test_ensure_both_and_the_edges() -> None:
    halves = np.concatenate([np.full((50, 2), 10.0), np.full((50, 2), 60.0)])
    cfg = SplitConfig(block_m=50.0, test_fraction=0.2)
    assert len(BlockSplit.for_anchors(halves, cfg).test_blocks) == 1  # neither alone is near
    off = SplitConfig(block_m=50.0, test_fraction=0.2, ensure_both=False)
    assert BlockSplit.for_anchors(halves, off).test_blocks == set()
    assert BlockSplit.for_anchors(halves, SplitConfig(test_fraction=0.0)).test_blocks == set()
    one_block = np.full((20, 2), 5.0)
    assert BlockSplit.for_anchors(one_block, cfg).test_blocks == set()
    assert BlockSplit.for_anchors(np.zeros((0, 2)), cfg).test_blocks == set()
