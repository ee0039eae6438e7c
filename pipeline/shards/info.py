"""Typed ``meta/info.json`` and ``meta/stats.json`` of a shards directory.

Both read into dataclasses that validate themselves and ignore unknown keys, so a
newer writer's extra fields never break an older reader; a different major
``codebase_version`` is an :class:`~pipeline.errors.IncompatibleError` whose message
gives the rebuild command.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import write_json
from pipeline.errors import BagFormatError, IncompatibleError, InputNotFoundError
from pipeline.shards.layout import CODEBASE_VERSION, REBUILD, SPLITS


@dataclass(frozen=True)
class FeatureInfo:
    """One column: element dtype, per-row shape (-1 = variable length) and nullability."""

    dtype: str
    shape: tuple[int, ...]
    nullable: bool = False

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureInfo:
        return cls(
            str(d["dtype"]), tuple(int(v) for v in d["shape"]), bool(d.get("nullable", False))
        )


#: the features of a sample row (schema ``samples``), with their array shapes
FEATURES: dict[str, FeatureInfo] = {
    "sample_id": FeatureInfo("string", ()),
    "bag_id": FeatureInfo("string", ()),
    "stamp_ns": FeatureInfo("int64", ()),
    "split": FeatureInfo("string", ()),
    "lidar_xyz": FeatureInfo("float32", (-1, 3)),
    "lidar_frame": FeatureInfo("uint8", (-1,)),
    "vel_hist": FeatureInfo("float32", (10, 2)),
    "goal_far": FeatureInfo("float32", (2,)),
    "goal_local": FeatureInfo("float32", (2,)),
    "traj_gt": FeatureInfo("float32", (16, 2)),
    "traj_expert": FeatureInfo("float32", (16, 2), nullable=True),
    "expert_dt": FeatureInfo("float32", (16,), nullable=True),
    "width_m": FeatureInfo("float32", (), nullable=True),
    "clutter": FeatureInfo("float32", (), nullable=True),
    "expert_jerk": FeatureInfo("float32", (), nullable=True),
    "length_ratio": FeatureInfo("float32", (), nullable=True),
    "challenge": FeatureInfo("bool", ()),
}

#: numeric features that get statistics, and their channel count (last axis)
STAT_FEATURES: dict[str, int] = {
    "lidar_xyz": 3,
    "vel_hist": 2,
    "goal_far": 2,
    "goal_local": 2,
    "traj_gt": 2,
    "traj_expert": 2,
    "expert_dt": 1,
    "width_m": 1,
    "clutter": 1,
    "expert_jerk": 1,
    "length_ratio": 1,
}


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InputNotFoundError(f"{path}: missing; build the shards with '{REBUILD}'")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise BagFormatError(f"{path}: not valid JSON ({err}); rebuild with '{REBUILD}'") from err
    if not isinstance(data, dict):
        raise BagFormatError(f"{path}: expected a JSON object; rebuild with '{REBUILD}'")
    return data


@dataclass
class DatasetInfo:
    """``meta/info.json``.

    Attributes:
        schema_version: version of the ``samples`` row schema.
        codebase_version: version of this layout (:data:`CODEBASE_VERSION`).
        counts: rows per split.
        features: column name -> FeatureInfo.
        bag_ids: source bags, sorted.
        params_hash: hash of the shard and challenge params.
        inputs_hash: hash of the params and every input file (skip key of re-runs).
        shards: split -> relative shard paths, in row order.
        bytes: split -> total bytes of its shard files.
        labels_dropped: split -> labels left out because the path passes within the
            metric's collision radius of an obstacle point of the sample's own cloud.
    """

    schema_version: str
    codebase_version: str = CODEBASE_VERSION
    counts: dict[str, int] = field(default_factory=dict)
    features: dict[str, FeatureInfo] = field(default_factory=lambda: dict(FEATURES))
    bag_ids: list[str] = field(default_factory=list)
    params_hash: str = ""
    inputs_hash: str = ""
    shards: dict[str, list[str]] = field(default_factory=dict)
    bytes: dict[str, int] = field(default_factory=dict)
    labels_dropped: dict[str, int] = field(default_factory=dict)

    def validate(self, where: str) -> None:
        """Raise unless the info is self-consistent and of a compatible layout version."""
        major = self.codebase_version.split(".")[0]
        if major != CODEBASE_VERSION.split(".")[0]:
            raise IncompatibleError(
                f"{where}: shards layout version {self.codebase_version} is incompatible with "
                f"{CODEBASE_VERSION} used by this release; rebuild them with '{REBUILD}'"
            )
        for split, n in self.counts.items():
            if split not in SPLITS or not isinstance(n, int) or n < 0:
                raise BagFormatError(
                    f"{where}: bad count {split!r}: {n!r}; rebuild with '{REBUILD}'"
                )
        for split in self.shards:
            if split not in SPLITS:
                raise BagFormatError(f"{where}: unknown split {split!r}; rebuild with '{REBUILD}'")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["features"] = {k: {**asdict(v), "shape": list(v.shape)} for k, v in self.features.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "info.json") -> DatasetInfo:
        """Build from a parsed info.json, ignoring unknown keys, then validate."""
        if "schema_version" not in d:
            raise BagFormatError(f"{where}: no schema_version; rebuild with '{REBUILD}'")
        try:
            info = cls(
                schema_version=str(d["schema_version"]),
                codebase_version=str(d.get("codebase_version", CODEBASE_VERSION)),
                counts={str(k): v for k, v in dict(d.get("counts", {})).items()},
                features={
                    str(k): FeatureInfo.from_dict(v) for k, v in dict(d.get("features", {})).items()
                },
                bag_ids=[str(b) for b in d.get("bag_ids", [])],
                params_hash=str(d.get("params_hash", "")),
                inputs_hash=str(d.get("inputs_hash", "")),
                shards={str(k): [str(p) for p in v] for k, v in dict(d.get("shards", {})).items()},
                bytes={str(k): int(v) for k, v in dict(d.get("bytes", {})).items()},
                labels_dropped={
                    str(k): int(v) for k, v in dict(d.get("labels_dropped", {})).items()
                },
            )
        except (KeyError, TypeError, ValueError) as err:
            raise BagFormatError(f"{where}: malformed ({err}); rebuild with '{REBUILD}'") from err
        info.validate(where)
        return info

    @classmethod
    def load(cls, path: Path) -> DatasetInfo:
        return cls.from_dict(_read_json(Path(path)), str(path))

    def save(self, path: Path) -> None:
        write_json(Path(path), self.to_dict())


@dataclass(frozen=True)
class FeatureStats:
    """Per-channel statistics of one numeric feature (lists have one value per channel)."""

    mean: list[float]
    std: list[float]
    min: list[float]
    max: list[float]
    count: int

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureStats:
        def floats(xs: list[Any]) -> list[float]:
            return [math.nan if v is None else float(v) for v in xs]

        return cls(
            floats(d["mean"]), floats(d["std"]), floats(d["min"]), floats(d["max"]), int(d["count"])
        )


def load_adequacy(path: Path) -> dict[str, Any] | None:
    """The ``_adequacy`` record of ``meta/stats.json`` (DESIGN §9), None if it has none."""
    from pipeline.shards.adequacy import ADEQUACY_KEY

    found = _read_json(Path(path)).get(ADEQUACY_KEY)
    return found if isinstance(found, dict) else None


def load_stats(path: Path) -> dict[str, FeatureStats]:
    """Read ``meta/stats.json`` (unknown top-level keys starting with ``_`` are ignored)."""
    data = _read_json(Path(path))
    try:
        return {k: FeatureStats.from_dict(v) for k, v in data.items() if not k.startswith("_")}
    except (KeyError, TypeError, ValueError) as err:
        raise BagFormatError(f"{path}: malformed stats ({err}); rebuild with '{REBUILD}'") from err


class StatsAccumulator:
    """Streaming per-channel count/sum/sum of squares/min/max (float64, NaN ignored)."""

    def __init__(self, channels: dict[str, int]) -> None:
        self.channels = dict(channels)
        self._n = {k: np.zeros(c) for k, c in channels.items()}
        self._s = {k: np.zeros(c) for k, c in channels.items()}
        self._ss = {k: np.zeros(c) for k, c in channels.items()}
        self._lo = {k: np.full(c, np.inf) for k, c in channels.items()}
        self._hi = {k: np.full(c, -np.inf) for k, c in channels.items()}

    def update(self, name: str, values: np.ndarray) -> None:
        """Add values of feature ``name``, any shape whose last axis is its channels."""
        c = self.channels[name]
        v = np.asarray(values, dtype=np.float64).reshape(-1, c)
        ok = np.isfinite(v)
        z = np.where(ok, v, 0.0)
        self._n[name] += ok.sum(axis=0)
        self._s[name] += z.sum(axis=0)
        self._ss[name] += (z * z).sum(axis=0)
        if len(v):
            self._lo[name] = np.minimum(self._lo[name], np.where(ok, v, np.inf).min(axis=0))
            self._hi[name] = np.maximum(self._hi[name], np.where(ok, v, -np.inf).max(axis=0))

    def result(self) -> dict[str, FeatureStats]:
        out: dict[str, FeatureStats] = {}
        for k in self.channels:
            n = self._n[k]
            safe = np.maximum(n, 1)
            mean = self._s[k] / safe
            var = np.maximum(self._ss[k] / safe - mean**2, 0.0)
            nan = np.full_like(mean, math.nan)
            out[k] = FeatureStats(
                mean=np.where(n > 0, mean, nan).tolist(),
                std=np.where(n > 0, np.sqrt(var), nan).tolist(),
                min=np.where(n > 0, self._lo[k], nan).tolist(),
                max=np.where(n > 0, self._hi[k], nan).tolist(),
                count=int(n.min()) if len(n) else 0,
            )
        return out


def save_stats(
    path: Path,
    stats: dict[str, FeatureStats],
    split: str,
    *,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write ``meta/stats.json`` (NaN for features without values is written as null).

    ``extra`` adds top-level entries whose keys start with ``_`` (e.g. ``_adequacy``),
    which :func:`load_stats` and the normalizers skip.
    """
    if extra and any(not k.startswith("_") for k in extra):
        raise ValueError(f"stats.json extra keys must start with '_': {sorted(extra)}")

    def clean(xs: list[float]) -> list[float | None]:
        return [None if not math.isfinite(x) else x for x in xs]

    body: dict[str, Any] = {"_split": split, **(extra or {})}
    for k, s in stats.items():
        body[k] = {
            "mean": clean(s.mean),
            "std": clean(s.std),
            "min": clean(s.min),
            "max": clean(s.max),
            "count": s.count,
        }
    write_json(Path(path), body)
