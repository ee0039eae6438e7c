"""The shards directory as a torch Dataset, its normalizer and its validation split.

Layout (DESIGN §3): ``SHARDS/{train,test,challenge}/part-*.parquet`` in table ``samples``
plus ``SHARDS/meta/stats.json``. Each shard is read once (the file memory-mapped; its
zstd pages are decompressed once into Arrow buffers, which compression makes unavoidable);
a row is then served as numpy *views* of those buffers (offset slicing for the
variable-length LiDAR lists), so ``__getitem__`` copies nothing until the collate pads
the batch. DataLoader workers fork after the read and share the buffers copy-on-write.

Point caps are deterministic: when a cloud holds more points than ``max_points``, the kept
subset is drawn by an RNG seeded from the sample id (crc32), so every worker, epoch and
machine sees the same points for the same sample.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import Dataset

from drift.errors import DataError, DataNotFoundError
from drift.metrics import MetricsConfig, obstacle_mask
from drift.models.base import HORIZON, VEL_FRAMES
from schemas import check_version

if TYPE_CHECKING:
    from collections.abc import Sequence

    from drift.models.base import Batch

SPLITS = ("train", "test", "challenge")
STATS_FILE = Path("meta") / "stats.json"


@dataclass
class DataConfig:
    """How samples become tensors.

    Attributes:
        max_points: cap of LiDAR points per sample fed to the model.
        max_obstacles: cap of obstacle points per sample (losses); None keeps all (metrics).
        obstacle_z_min: lower edge of the obstacle height band above the local ground
            (metres; the same ground removal as the metrics, :func:`drift.metrics.obstacle_mask`).
        obstacle_z_max: upper edge of the obstacle height band.
        val_fraction: share of the train split held out for validation (by sample_id hash).
        cache: keep each sample's capped points and obstacle points in memory after its
            first read (the obstacle band's ground estimate is most of a sample's cost);
            about ``12 * (max_points + max_obstacles)`` bytes per sample and per loader
            worker, so turn it off for datasets that do not fit.
    """

    max_points: int = 4096
    max_obstacles: int | None = 1024
    obstacle_z_min: float = 0.2
    obstacle_z_max: float = 1.5
    val_fraction: float = 0.1
    cache: bool = True


def _channel_stats(entry: Any, channels: int, key: str) -> np.ndarray:
    """One statistic per channel from a scalar, per-channel or per-element entry."""
    flat = np.asarray(entry[key], dtype=np.float64).reshape(-1)
    if flat.size == 1:
        return np.repeat(flat, channels)
    arr = flat.reshape(-1, channels)
    # per-element stats (e.g. 32 values of traj_gt) reduce to per-channel ones
    reduce = {"min": np.min, "max": np.max}.get(key, np.mean)
    out: np.ndarray = reduce(arr, axis=0)
    return out


def _features(stats: dict[str, Any]) -> dict[str, Any]:
    # Accept both a flat {feature: {...}} mapping and one nested under "features".
    inner = stats.get("features")
    return inner if isinstance(inner, dict) else stats


class Normalizer(torch.nn.Module):
    """Scales trajectories/goals to [-1, 1] (min/max of ``traj_gt``) and the velocity
    history to zero mean, unit std. Built from ``meta/stats.json``; its buffers travel in
    the planner's state dict, so a checkpoint carries the stats it was trained with."""

    traj_lo: torch.Tensor
    traj_hi: torch.Tensor
    vel_mean: torch.Tensor
    vel_std: torch.Tensor

    def __init__(
        self,
        traj_lo: Sequence[float] = (-15.0, -15.0),
        traj_hi: Sequence[float] = (15.0, 15.0),
        vel_mean: Sequence[float] = (0.0, 0.0),
        vel_std: Sequence[float] = (1.0, 1.0),
    ) -> None:
        super().__init__()
        lo = torch.tensor(traj_lo, dtype=torch.float32)
        hi = torch.tensor(traj_hi, dtype=torch.float32)
        # a degenerate channel (e.g. all-zero lateral offsets) must not divide by zero
        hi = torch.maximum(hi, lo + 1e-3)
        self.register_buffer("traj_lo", lo)
        self.register_buffer("traj_hi", hi)
        self.register_buffer("vel_mean", torch.tensor(vel_mean, dtype=torch.float32))
        self.register_buffer("vel_std", torch.tensor(vel_std, dtype=torch.float32).clamp_min(1e-3))

    @classmethod
    def from_stats(cls, stats: dict[str, Any], where: str = "stats.json") -> Normalizer:
        """Build from the dataset's stats mapping (per-channel mean/std/min/max)."""
        feats = _features(stats)
        try:
            traj = feats["traj_gt"]
            vel = feats["vel_hist"]
            lo = _channel_stats(traj, 2, "min")
            hi = _channel_stats(traj, 2, "max")
            vm = _channel_stats(vel, 2, "mean")
            vs = _channel_stats(vel, 2, "std")
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(
                f"{where}: needs per-channel min/max of 'traj_gt' and mean/std of 'vel_hist' "
                f"({type(err).__name__}: {err}); rebuild the shards with 'drift-data shard'"
            ) from err
        # symmetric box around the origin keeps 0 m at 0 and covers both turn directions
        return cls(lo.tolist(), hi.tolist(), vm.tolist(), vs.tolist())

    def traj_to_norm(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.traj_lo) / (self.traj_hi - self.traj_lo) * 2.0 - 1.0

    def traj_to_metres(self, x: torch.Tensor) -> torch.Tensor:
        return (x + 1.0) * 0.5 * (self.traj_hi - self.traj_lo) + self.traj_lo

    def vel_to_norm(self, v: torch.Tensor) -> torch.Tensor:
        return (v - self.vel_mean) / self.vel_std


def load_stats(shards: Path) -> dict[str, Any]:
    """``SHARDS/meta/stats.json`` as a dict."""
    path = Path(shards) / STATS_FILE
    if not path.is_file():
        raise DataNotFoundError(
            f"{path}: missing; a shards directory needs meta/stats.json "
            "(build it with 'drift-data shard')"
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DataError(f"{path}: not valid JSON ({err}); rebuild with 'drift-data shard'") from err
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object of per-feature stats")
    return data


def split_files(shards: Path, split: str) -> list[Path]:
    """The Parquet files of one split, sorted."""
    if split not in SPLITS:
        raise DataError(f"unknown split '{split}'; use one of {', '.join(SPLITS)}")
    root = Path(shards)
    if not root.is_dir():
        raise DataNotFoundError(f"{root}: shards directory not found; pass the dataset folder")
    files = sorted((root / split).glob("*.parquet"))
    if not files:
        raise DataNotFoundError(
            f"{root / split}: no *.parquet shards for split '{split}'; "
            "run 'drift-data shard' (or 'drift-data filter-challenge' for challenge)"
        )
    return files


def is_validation(sample_id: str, fraction: float) -> bool:
    """Deterministic hold-out: crc32 of the sample id, independent of order and machine."""
    return (zlib.crc32(sample_id.encode()) % 10_000) < round(fraction * 10_000)


def _fixed(col: pa.ChunkedArray, width: int) -> np.ndarray:
    arr = col.combine_chunks()
    values: np.ndarray = arr.values.to_numpy(zero_copy_only=False)
    return values.reshape(len(arr), width)


@dataclass
class _Shard:
    """One shard's columns as numpy views of its Arrow buffers."""

    xyz: np.ndarray  # flat float32, N*3 for every row
    xyz_off: np.ndarray  # row offsets into xyz
    frame: np.ndarray
    frame_off: np.ndarray
    vel: np.ndarray
    goal_far: np.ndarray
    goal: np.ndarray
    traj: np.ndarray
    sample_id: list[str]
    stamp_ns: np.ndarray
    challenge: np.ndarray


def _read_shard(path: Path) -> _Shard:
    try:
        pf = pq.ParquetFile(path, memory_map=True)
    except (OSError, pa.ArrowInvalid) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err}); rebuild the shards") from err
    check_version("samples", pf.schema_arrow.metadata, str(path))
    t = pf.read()
    xyz = t.column("lidar_xyz").combine_chunks()
    frame = t.column("lidar_frame").combine_chunks()
    return _Shard(
        xyz=xyz.values.to_numpy(zero_copy_only=False),
        xyz_off=xyz.offsets.to_numpy(),
        frame=frame.values.to_numpy(zero_copy_only=False),
        frame_off=frame.offsets.to_numpy(),
        vel=_fixed(t.column("vel_hist"), 2 * VEL_FRAMES),
        goal_far=_fixed(t.column("goal_far"), 2),
        goal=_fixed(t.column("goal_local"), 2),
        traj=_fixed(t.column("traj_gt"), 2 * HORIZON),
        sample_id=t.column("sample_id").to_pylist(),
        stamp_ns=t.column("stamp_ns").to_numpy(),
        challenge=t.column("challenge").to_numpy(zero_copy_only=False),
    )


def subsample_indices(n: int, cap: int | None, sample_id: str, salt: int) -> np.ndarray | None:
    """Sorted indices of a deterministic ``cap``-subset of ``n`` points (None: keep all)."""
    if cap is None or n <= cap:
        return None
    rng = np.random.default_rng(zlib.crc32(sample_id.encode()) + salt)
    return np.sort(rng.choice(n, size=cap, replace=False))


class ShardDataset(Dataset[dict[str, Any]]):
    """Rows of one split (optionally its train or validation part) as numpy dicts.

    Args:
        shards: the shards directory.
        split: ``train``, ``test`` or ``challenge``.
        cfg: point caps, obstacle band and validation fraction.
        part: ``all``, ``train`` (train minus validation) or ``val``.
        share: another dataset of the same split whose loaded shards this one reuses
            (the train and validation parts of one split), instead of reading them again.
    """

    def __init__(
        self,
        shards: Path,
        split: str,
        cfg: DataConfig | None = None,
        part: str = "all",
        share: ShardDataset | None = None,
    ) -> None:
        self.cfg = cfg or DataConfig()
        self.files = split_files(Path(shards), split)
        self.shards: list[_Shard]
        if share is not None and share.files == self.files:
            self.shards = share.shards
        else:
            self.shards = [_read_shard(f) for f in self.files]
        index = [(s, r) for s, sh in enumerate(self.shards) for r in range(len(sh.sample_id))]
        if part != "all":
            if part not in ("train", "val"):
                raise DataError(f"unknown part '{part}'; use all, train or val")
            want_val = part == "val"
            index = [
                (s, r)
                for s, r in index
                if is_validation(self.shards[s].sample_id[r], self.cfg.val_fraction) == want_val
            ]
        self.index = np.asarray(index, dtype=np.int64).reshape(-1, 2)
        self._clouds: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def sample_ids(self) -> list[str]:
        return [self.shards[s].sample_id[r] for s, r in self.index]

    def __getitem__(self, i: int) -> dict[str, Any]:
        s, r = (int(v) for v in self.index[i])
        sh = self.shards[s]
        sid = sh.sample_id[r]
        cloud = self._clouds.get(i)
        if cloud is None:
            cloud = _capped_cloud(sh, r, sid, self.cfg)
            if self.cfg.cache:
                self._clouds[i] = cloud
        xyz, frame, obst = cloud
        return {
            "sample_id": sid,
            "stamp_ns": int(sh.stamp_ns[r]),
            "points": xyz,
            "points_frame": frame,
            "obstacles": obst,
            "vel_hist": sh.vel[r].reshape(VEL_FRAMES, 2),
            "goal": sh.goal[r],
            "goal_far": sh.goal_far[r],
            "traj": sh.traj[r].reshape(HORIZON, 2),
            "challenge": bool(sh.challenge[r]),
        }


def _capped_cloud(
    sh: _Shard, r: int, sid: str, cfg: DataConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One row's points, their frame index and its obstacle points, capped (seeded by id)."""
    xyz = sh.xyz[sh.xyz_off[r] : sh.xyz_off[r + 1]].reshape(-1, 3)
    frame = sh.frame[sh.frame_off[r] : sh.frame_off[r + 1]]
    band = MetricsConfig(obstacle_z_min=cfg.obstacle_z_min, obstacle_z_max=cfg.obstacle_z_max)
    obst = xyz[obstacle_mask(xyz, band)]
    keep = subsample_indices(len(xyz), cfg.max_points, sid, 0)
    if keep is not None:
        xyz, frame = xyz[keep], frame[keep]
    keep_o = subsample_indices(len(obst), cfg.max_obstacles, sid, 1)
    if keep_o is not None:
        obst = obst[keep_o]
    return xyz, frame, obst


def _pad(arrays: Sequence[np.ndarray], width: int) -> tuple[torch.Tensor, torch.Tensor]:
    n = max(1, max(len(a) for a in arrays))
    out = np.zeros((len(arrays), n, width), dtype=np.float32)
    mask = np.zeros((len(arrays), n), dtype=bool)
    for i, a in enumerate(arrays):
        out[i, : len(a)] = a.reshape(len(a), width)
        mask[i, : len(a)] = True
    return torch.from_numpy(out), torch.from_numpy(mask)


def collate(rows: Sequence[dict[str, Any]]) -> Batch:
    """Stack rows into the batch contract of ``drift.models.base`` (padded + masks).

    ``sample_id`` is not a tensor; it is returned under the same dict for bookkeeping by
    :func:`collate_with_ids`.
    """
    pts, pmask = _pad([r["points"] for r in rows], 3)
    frame, _ = _pad([r["points_frame"].astype(np.float32) for r in rows], 1)
    obst, omask = _pad([r["obstacles"] for r in rows], 3)
    return {
        "points": pts,
        "points_mask": pmask,
        "points_frame": frame[..., 0].to(torch.int64),
        "obstacles": obst,
        "obstacles_mask": omask,
        "vel_hist": torch.from_numpy(np.stack([r["vel_hist"] for r in rows]).astype(np.float32)),
        "goal": torch.from_numpy(np.stack([r["goal"] for r in rows]).astype(np.float32)),
        "goal_far": torch.from_numpy(np.stack([r["goal_far"] for r in rows]).astype(np.float32)),
        "traj": torch.from_numpy(np.stack([r["traj"] for r in rows]).astype(np.float32)),
    }


def collate_with_ids(rows: Sequence[dict[str, Any]]) -> tuple[Batch, list[str]]:
    """:func:`collate` plus the rows' sample ids, in order."""
    return collate(rows), [str(r["sample_id"]) for r in rows]


def seed_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: numpy seeded from torch's per-worker seed."""
    np.random.seed(torch.initial_seed() % 2**32)


def batch_to(batch: Batch, device: torch.device | str) -> Batch:
    return {k: v.to(device) for k, v in batch.items()}
