"""The spatially disjoint train/test split (DESIGN §4).

Blocks are ``block_m`` squares of the bag's odom frame, keyed by
``floor(xy / block_m)``. Each bag picks its own test blocks so that about
``test_fraction`` of *its anchors* are test: the blocks it visits are walked in the
order of a seeded hash of their key (read as a number in [0, 1)), and a block joins
the test set when that brings the bag's test share closer to ``test_fraction``. So
every bag that visits a few blocks feeds the test split in proportion to its length,
and no single drive ends up holding most of the test places (DESIGN §9). The hash
(blake2b) does not depend on the Python process, so the split is the same on every
machine; whole blocks are test or train, so the split stays spatially disjoint.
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
        """Test blocks of one bag holding about ``test_fraction`` of its anchors.

        Args:
            anchor_xy: (K, 2) the bag's anchor positions in its odom frame.
            cfg: the ``split`` section (block_m, test_fraction, seed, ensure_both).

        The visited blocks are taken in hash order; a block joins the test set when
        its anchors bring the test count closer to ``test_fraction * K`` (so one block
        holding most of the drive is skipped for smaller ones later in the order). With
        ``ensure_both`` and two or more visited blocks, a bag whose walk picked no test
        block gets the one whose share is nearest the target, and a bag whose walk
        picked every block gives back the one whose removal lands nearest it.
        """
        keys = block_keys(anchor_xy, cfg.block_m).reshape(-1, 2)
        if len(keys) == 0:
            return cls(cfg.block_m, set())
        blocks, counts = np.unique(keys, axis=0, return_counts=True)
        count = {(int(a), int(b)): int(c) for (a, b), c in zip(blocks, counts, strict=True)}
        scores = {k: unit_hash(cfg.seed, "block", *k) for k in count}
        target = cfg.test_fraction * len(keys)
        test: set[tuple[int, int]] = set()
        taken = 0
        for k in sorted(count, key=lambda k: (scores[k], k)):
            if abs(taken + count[k] - target) < abs(taken - target):
                test.add(k)
                taken += count[k]
        if cfg.ensure_both and len(count) >= 2 and 0 < cfg.test_fraction < 1:
            if not test:
                test = {min(count, key=lambda k: (abs(count[k] - target), scores[k], k))}
            elif test == set(count):
                test.discard(
                    min(count, key=lambda k: (abs(taken - count[k] - target), -scores[k], k))
                )
        return cls(cfg.block_m, test)

    def test_share(self, anchor_xy: np.ndarray) -> float:
        """The share of (K, 2) anchors that lie in a test block (0 for none)."""
        flags = self.is_test(np.asarray(anchor_xy).reshape(-1, 2))
        return float(flags.mean()) if len(flags) else 0.0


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
