"""Every format constant of the shards directory in one place (DESIGN §3, LeRobot style).

Layout::

    dataset/
      meta/info.json     # DatasetInfo: versions, counts, features, sources, shard list
      meta/stats.json    # per-feature mean/std/min/max/count over the train split
      train/part-00000.parquet
      test/part-00000.parquet
      challenge/part-00000.parquet   # written by `drift-data filter-challenge`
"""

from __future__ import annotations

from typing import Final

#: version of the directory layout and meta files (not of the row schema, see schemas/)
CODEBASE_VERSION: Final = "1.0"

INFO_PATH: Final = "meta/info.json"
STATS_PATH: Final = "meta/stats.json"
SHARD_PATH: Final = "{split}/part-{index:05d}.parquet"
SHARD_GLOB: Final = "part-*.parquet"

TRAIN: Final = "train"
TEST: Final = "test"
CHALLENGE: Final = "challenge"
SPLITS: Final = (TRAIN, TEST, CHALLENGE)

#: `drift-data validate`'s default bar: a test split with fewer distinct places (the
#: adequacy record's 1 m cells) cannot rank planners
MIN_TEST_PLACES: Final = 100

#: the split whose statistics normalize the model
STATS_SPLIT: Final = TRAIN

#: default cap of one shard file (the design asks for about 64-128 MB)
DEFAULT_MAX_SHARD_MB: Final = 96.0
#: rows per Parquet row group, so readers can stream a shard
ROW_GROUP_ROWS: Final = 256

#: the rebuild command named by compatibility errors
REBUILD: Final = "drift-data shard --force"


def shard_path(split: str, index: int) -> str:
    """Relative path of shard ``index`` of ``split``."""
    return SHARD_PATH.format(split=split, index=index)
