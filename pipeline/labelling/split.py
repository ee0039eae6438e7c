"""The spatially disjoint train/test split (DESIGN §4).

Blocks are ``block_m`` squares of the bag's odom frame, keyed by
``floor(xy / block_m)``. A block is a test block when a seeded hash of its key,
read as a number in [0, 1), is below ``test_fraction``. The hash (blake2b) does not
depend on the Python process, so the split is the same on every machine.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence

    from pipeline.labelling.config import SplitConfig

TRAIN = "train"
TEST = "test"


def unit_hash(seed: int, *parts: object) -> float:
    """A reproducible number in [0, 1) for ``parts`` under ``seed``."""
    key = "|".join([str(seed), *map(str, parts)]).encode()
    return int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "big") / 2**64


def block_keys(xy: np.ndarray, block_m: float) -> np.ndarray:
    """(..., 2) int64 block keys of (..., 2) odom points."""
    return np.floor(np.asarray(xy, dtype=np.float64) / block_m).astype(np.int64)


@dataclass
class BlockSplit:
    """Which blocks of one bag are test blocks."""

    block_m: float
    test_blocks: set[tuple[int, int]]

    def is_test(self, xy: np.ndarray) -> np.ndarray:
        """(...,) bool: whether each (..., 2) point lies in a test block."""
        keys = block_keys(xy, self.block_m)
        flat = keys.reshape(-1, 2)
        if not self.test_blocks or len(flat) == 0:
            return np.zeros(keys.shape[:-1], dtype=bool)
        tb = np.array(sorted(self.test_blocks), dtype=np.int64)
        # encode both pairs as one complex number for a vectorized membership test
        enc = flat[:, 0] + 1j * flat[:, 1]
        hit = np.isin(enc, tb[:, 0] + 1j * tb[:, 1])
        return hit.reshape(keys.shape[:-1])

    @classmethod
    def for_anchors(cls, anchor_xy: np.ndarray, cfg: SplitConfig) -> BlockSplit:
        """Hash every block the anchors visit; optionally make sure both splits occur."""
        keys = block_keys(anchor_xy, cfg.block_m).reshape(-1, 2)
        visited = sorted({(int(a), int(b)) for a, b in np.unique(keys, axis=0)})
        scores = {k: unit_hash(cfg.seed, "block", *k) for k in visited}
        test = {k for k, v in scores.items() if v < cfg.test_fraction}
        if cfg.ensure_both and len(visited) >= 2 and 0 < cfg.test_fraction < 1:
            if not test:
                test = {min(visited, key=lambda k: scores[k])}
            elif test == set(visited):
                test.discard(max(visited, key=lambda k: scores[k]))
        return cls(cfg.block_m, test)


def bag_test_set(bag_ids: Sequence[str], cfg: SplitConfig) -> set[str]:
    """With ``split.by: bag``: the bag ids held out for test.

    ``test_bags`` entries match a bag id or its stem (the id after the hash and its
    first ``-`` or ``_``);
    otherwise bags are hashed against ``test_fraction``, keeping at least one bag in
    each split when there are two or more.
    """
    if cfg.test_bags:
        wanted = set(cfg.test_bags)
        return {
            b for b in bag_ids if b in wanted or any(b.split(sep, 1)[-1] in wanted for sep in "-_")
        }
    scores = {b: unit_hash(cfg.seed, "bag", b) for b in bag_ids}
    test = {b for b, v in scores.items() if v < cfg.test_fraction}
    if cfg.ensure_both and len(bag_ids) >= 2 and 0 < cfg.test_fraction < 1:
        if not test:
            test = {min(bag_ids, key=lambda b: scores[b])}
        elif test == set(bag_ids):
            test.discard(max(bag_ids, key=lambda b: scores[b]))
    return test
