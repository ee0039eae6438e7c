"""The shards directory as a torch Dataset, its normalizer and its validation split.

Layout (DESIGN §3): ``SHARDS/{train,test,challenge}/part-*.parquet`` in table ``samples``
plus ``SHARDS/meta/stats.json``. Each shard is read once (the file memory-mapped; its
zstd pages are decompressed once into Arrow buffers, which compression makes unavoidable);
a row is then served as numpy *views* of those buffers (offset slicing for the
variable-length LiDAR lists), so ``__getitem__`` copies nothing until the collate pads
the batch. DataLoader workers fork after the read and share the buffers copy-on-write.

Point caps are deterministic: when a cloud holds more points than ``max_points``, the kept
subset is drawn by an RNG seeded from the sample id (crc32), so every worker, epoch and
machine sees the same points for the same sample. The cap keeps obstacle points first (up
to ``obstacle_share`` of it): a cloud is mostly ground, and a uniform cap thins out the
few points a planner must avoid.

Every point carries its height above the cloud's own ground estimate (``points_hag``)
and whether it lies in the obstacle band (``points_obst``), computed on the whole cloud
before the cap with the metrics' code (:func:`pipeline.geometry.obstacles.
height_above_ground`), so the encoder sees obstacles exactly as PCR counts them, and the
same points at training and at evaluation (``max_points`` is the training run's in both;
only the loss/metric obstacle set ``obstacles`` differs: capped for L_coll, whole for
the metrics).

Augmentation (train part only, ``augment``): a random rotation about the robot by up to
``augment_yaw_deg`` and, with probability one half, a mirror about the x axis (the angular
velocity flips sign). Both map an A* label to the A* label of the moved scene, since the
labels are planned on the scene alone.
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
from drift.metrics import MetricsConfig
from drift.models.base import HORIZON, VEL_FRAMES
from pipeline.geometry.obstacles import height_above_ground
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
            about ``17 * max_points + 12 * max_obstacles`` bytes per sample and per loader
            worker, so turn it off for datasets that do not fit.
        obstacle_share: the point cap keeps obstacle points first, up to this share of it.
        augment: rotate and mirror training rows (never validation or evaluation rows).
        augment_yaw_deg: rotations are uniform in [-augment_yaw_deg, augment_yaw_deg].
        augment_mirror: mirror half of the training rows about the x axis.
        line_hit_share: draw training rows whose straight line to the goal collides
            (with the row's capped obstacle set, L_coll's) with this expected share of
            every batch, by sampling with replacement; None draws each row once per
            epoch. The straight line is clear in most rows, so without it a few hundred
            steps teach the plan that goes straight at the goal.
    """

    max_points: int = 4096
    max_obstacles: int | None = 1024
    obstacle_z_min: float = 0.2
    obstacle_z_max: float = 1.5
    val_fraction: float = 0.1
    cache: bool = True
    obstacle_share: float = 0.5
    augment: bool = False
    augment_yaw_deg: float = 180.0
    augment_mirror: bool = True
    line_hit_share: float | None = None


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


def priority_indices(
    priority: np.ndarray, cap: int | None, share: float, sample_id: str, salt: int
) -> np.ndarray | None:
    """Sorted indices of a deterministic ``cap``-subset that keeps ``priority`` points first.

    Priority points fill up to ``share`` of the cap (all of it when the others run
    short), the others the rest; each part is drawn by an RNG seeded from the sample id.
    None: keep all.
    """
    n = len(priority)
    if cap is None or n <= cap:
        return None
    rng = np.random.default_rng(zlib.crc32(sample_id.encode()) + salt)
    first, rest = np.flatnonzero(priority), np.flatnonzero(~priority)
    k_first = min(len(first), round(cap * share))
    k_rest = min(len(rest), cap - k_first)
    k_first = min(len(first), cap - k_rest)
    pick = np.concatenate(
        [
            rng.choice(first, size=k_first, replace=False),
            rng.choice(rest, size=k_rest, replace=False),
        ]
    )
    return np.sort(pick)


def scene_arrays(
    xyz: np.ndarray, frame: np.ndarray, sid: str, cfg: DataConfig
) -> dict[str, np.ndarray]:
    """One sample's model inputs from its whole cloud (see the module docstring).

    Returns ``points`` (≤ max_points, obstacles first), ``points_frame``, ``points_hag``
    (height above the cloud's ground), ``points_obst`` (in the obstacle band) and
    ``obstacles`` (the band's points, capped at ``max_obstacles``: L_coll's set; all of
    them when the cap is None: the metrics' set).
    """
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    band = MetricsConfig(obstacle_z_min=cfg.obstacle_z_min, obstacle_z_max=cfg.obstacle_z_max)
    hag = height_above_ground(xyz, band.ground_cell_m, band.ground_window_cells).astype(np.float32)
    is_obst = (hag >= band.obstacle_z_min) & (hag <= band.obstacle_z_max)
    obst = xyz[is_obst]
    keep_o = subsample_indices(len(obst), cfg.max_obstacles, sid, 1)
    if keep_o is not None:
        obst = obst[keep_o]
    keep = priority_indices(is_obst, cfg.max_points, cfg.obstacle_share, sid, 0)
    if keep is not None:
        xyz, frame, hag, is_obst = xyz[keep], frame[keep], hag[keep], is_obst[keep]
    return {
        "points": xyz,
        "points_frame": frame,
        "points_hag": hag,
        "points_obst": is_obst,
        "obstacles": obst,
    }


def augment_row(row: dict[str, Any], rng: np.random.Generator, cfg: DataConfig) -> dict[str, Any]:
    """A rotated (and maybe mirrored) copy of one row: every xy about the robot's origin."""
    yaw = float(np.deg2rad(rng.uniform(-cfg.augment_yaw_deg, cfg.augment_yaw_deg)))
    mirror = bool(cfg.augment_mirror and rng.random() < 0.5)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]], dtype=np.float32)
    if mirror:
        rot = rot @ np.diag([1.0, -1.0]).astype(np.float32)
    out = dict(row)
    for key in ("points", "obstacles"):
        pts = np.array(row[key], dtype=np.float32, copy=True)
        pts[:, :2] = pts[:, :2] @ rot.T
        out[key] = pts
    for key in ("goal", "goal_far", "traj"):
        out[key] = (np.asarray(row[key], dtype=np.float32) @ rot.T).astype(np.float32)
    if mirror:
        vel = np.array(row["vel_hist"], dtype=np.float32, copy=True)
        vel[:, 1] = -vel[:, 1]
        out["vel_hist"] = vel
    return out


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
        self._clouds: dict[int, dict[str, np.ndarray]] = {}
        # augmentation: training rows only, from a generator the caller may reseed
        self.augment = bool(self.cfg.augment and part == "train")
        self.rng = np.random.default_rng(0)
        self.aug_seed = 0

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def sample_ids(self) -> list[str]:
        return [self.shards[s].sample_id[r] for s, r in self.index]

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        """Row ``key``, or ``(row, epoch)``: then its augmentation is drawn from a generator
        seeded by (``aug_seed``, epoch, row), the same in every process and worker
        (:class:`drift.distributed.GlobalBatchSampler` hands out such keys)."""
        if isinstance(key, tuple):
            i, epoch = int(key[0]), int(key[1])
            rng = np.random.default_rng([self.aug_seed, epoch, i])
        else:
            i, rng = int(key), self.rng
        s, r = (int(v) for v in self.index[i])
        sh = self.shards[s]
        sid = sh.sample_id[r]
        cloud = self._clouds.get(i)
        if cloud is None:
            xyz = sh.xyz[sh.xyz_off[r] : sh.xyz_off[r + 1]].reshape(-1, 3)
            frame = sh.frame[sh.frame_off[r] : sh.frame_off[r + 1]]
            cloud = scene_arrays(xyz, frame, sid, self.cfg)
            if self.cfg.cache:
                self._clouds[i] = cloud
        row = {
            "sample_id": sid,
            "stamp_ns": int(sh.stamp_ns[r]),
            **cloud,
            "vel_hist": sh.vel[r].reshape(VEL_FRAMES, 2),
            "goal": sh.goal[r],
            "goal_far": sh.goal_far[r],
            "traj": sh.traj[r].reshape(HORIZON, 2),
            "challenge": bool(sh.challenge[r]),
        }
        return augment_row(row, rng, self.cfg) if self.augment else row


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
    hag, _ = _pad([np.asarray(r["points_hag"], np.float32) for r in rows], 1)
    is_obst, _ = _pad([np.asarray(r["points_obst"], np.float32) for r in rows], 1)
    obst, omask = _pad([r["obstacles"] for r in rows], 3)
    return {
        "points": pts,
        "points_mask": pmask,
        "points_frame": frame[..., 0].to(torch.int64),
        "points_hag": hag[..., 0],
        "points_obst": is_obst[..., 0] > 0.5,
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
    """DataLoader ``worker_init_fn``: numpy and the dataset's augmentation generator seeded
    from torch's per-worker seed (each worker a different stream)."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    info = torch.utils.data.get_worker_info()
    ds = getattr(info, "dataset", None)
    if isinstance(ds, ShardDataset):
        ds.rng = np.random.default_rng(seed)


def batch_to(batch: Batch, device: torch.device | str) -> Batch:
    return {k: v.to(device) for k, v in batch.items()}
