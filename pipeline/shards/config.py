"""Typed configuration of ``drift-data shard`` (params.yaml section ``shard``)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import BagFormatError
from pipeline.shards.layout import DEFAULT_MAX_SHARD_MB


@dataclass(frozen=True)
class ShardConfig:
    """The ``shard`` section.

    Attributes:
        crop_radius_m: keep LiDAR points within this horizontal radius of the anchor.
        voxel_m: voxel size of the per-frame downsampling (one centroid per voxel).
        max_shard_mb: cap on one shard file (uncompressed Arrow size, so files are smaller).
        seed: recorded for provenance; rows are deterministic given the labels.
        check_labels: leave out labels that collide with their own sample cloud by the
            metric's test (params ``metrics``), so the ground truth scores PCR 0.
    """

    crop_radius_m: float = 30.0
    voxel_m: float = 0.1
    max_shard_mb: float = DEFAULT_MAX_SHARD_MB
    seed: int = 0
    check_labels: bool = True

    def __post_init__(self) -> None:
        for name in ("crop_radius_m", "voxel_m", "max_shard_mb"):
            if not float(getattr(self, name)) > 0:
                raise BagFormatError(f"shard.{name} must be > 0; fix params.yaml")
