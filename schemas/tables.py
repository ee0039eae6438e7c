"""Arrow schemas of every table, with one version per table."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import pyarrow as pa

if TYPE_CHECKING:
    from collections.abc import Mapping

VERSION_KEY = b"schema_version"
TABLE_KEY = b"table"


class SchemaVersionError(Exception):
    """A table was written by an incompatible version of the pipeline."""


@dataclass(frozen=True)
class TableSpec:
    """One table: its name, version, Arrow schema and the command that rebuilds it."""

    name: str
    version: str
    schema: pa.Schema
    rebuild: str

    @property
    def major(self) -> int:
        return int(self.version.split(".")[0])


def _f32_list() -> pa.DataType:
    return pa.list_(pa.float32())


SCANS = TableSpec(
    name="scans",
    version="1.0",
    rebuild="drift-data extract BAG --force",
    schema=pa.schema(
        [
            pa.field("stamp_ns", pa.int64(), nullable=False),
            pa.field("log_time_ns", pa.int64(), nullable=False),
            pa.field("frame_id", pa.string()),
            pa.field("n_points", pa.int32(), nullable=False),
            pa.field("x", _f32_list()),
            pa.field("y", _f32_list()),
            pa.field("z", _f32_list()),
            pa.field("intensity", _f32_list()),
            pa.field("ring", pa.list_(pa.uint16())),
            pa.field("t_offset", _f32_list()),
        ]
    ),
)

ODOM = TableSpec(
    name="odom",
    version="1.0",
    rebuild="drift-data extract BAG --force",
    schema=pa.schema(
        [
            pa.field("stamp_ns", pa.int64(), nullable=False),
            *(pa.field(c, pa.float64()) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")),
            *(pa.field(c, pa.float64()) for c in ("vx", "vy", "wz")),
            pa.field("frame_id", pa.string()),
            pa.field("child_frame_id", pa.string()),
        ]
    ),
)

# Ground-truth poses of a log (e.g. from a simulator or motion capture), same layout as odom.
TRUTH = TableSpec(
    name="truth",
    version="1.0",
    rebuild="drift-data simulate --force",
    schema=pa.schema(
        [
            pa.field("stamp_ns", pa.int64(), nullable=False),
            *(pa.field(c, pa.float64()) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")),
        ]
    ),
)

POSES = TableSpec(
    name="poses",
    version="1.0",
    rebuild="drift-data register --force",
    schema=pa.schema(
        [
            pa.field("scan_index", pa.int32(), nullable=False),
            pa.field("stamp_ns", pa.int64(), nullable=False),
            # base_link pose in odom at the scan stamp, after refinement
            *(pa.field(c, pa.float64()) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")),
            # the same pose from odometry alone
            *(pa.field(f"odom_{c}", pa.float64()) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")),
            pa.field("icp_fitness", pa.float32()),
            pa.field("icp_rmse", pa.float32()),
            pa.field("source", pa.string()),  # "icp" or "odom"
        ]
    ),
)

LABELS = TableSpec(
    name="labels",
    version="1.1",
    rebuild="drift-data label --force",
    schema=pa.schema(
        [
            pa.field("sample_id", pa.string(), nullable=False),
            pa.field("bag_id", pa.string(), nullable=False),
            pa.field("stamp_ns", pa.int64(), nullable=False),
            pa.field("split", pa.string(), nullable=False),
            pa.field("scan_indices", pa.list_(pa.int32(), 3)),  # newest first
            pa.field("anchor_pose", pa.list_(pa.float64(), 3)),  # x, y, yaw in the map frame
            pa.field("vel_hist", pa.list_(pa.float32(), 20)),
            pa.field("goal_far", pa.list_(pa.float32(), 2)),
            pa.field("goal_local", pa.list_(pa.float32(), 2)),
            pa.field("traj_gt", pa.list_(pa.float32(), 32)),
            pa.field("astar_length_m", pa.float32()),
            pa.field("traj_expert", pa.list_(pa.float32(), 32)),
            pa.field("expert_dt", pa.list_(pa.float32(), 16)),
            # jerk of the driven path over the expert segment (DESIGN §5), m/s^3
            pa.field("expert_jerk", pa.float32()),
        ]
    ),
)

SAMPLES = TableSpec(
    name="samples",
    version="1.0",
    rebuild="drift-data shard --force",
    schema=pa.schema(
        [
            pa.field("sample_id", pa.string(), nullable=False),
            pa.field("bag_id", pa.string(), nullable=False),
            pa.field("stamp_ns", pa.int64(), nullable=False),
            pa.field("split", pa.string(), nullable=False),
            pa.field("lidar_xyz", pa.large_list(pa.float32()), nullable=False),  # flat N*3
            pa.field("lidar_frame", pa.large_list(pa.uint8()), nullable=False),  # N
            pa.field("vel_hist", pa.list_(pa.float32(), 20), nullable=False),  # 10x2
            pa.field("goal_far", pa.list_(pa.float32(), 2), nullable=False),
            pa.field("goal_local", pa.list_(pa.float32(), 2), nullable=False),
            pa.field("traj_gt", pa.list_(pa.float32(), 32), nullable=False),  # 16x2
            pa.field("traj_expert", pa.list_(pa.float32(), 32)),  # 16x2 or null
            pa.field("expert_dt", pa.list_(pa.float32(), 16)),
            pa.field("width_m", pa.float32()),
            pa.field("clutter", pa.float32()),
            pa.field("expert_jerk", pa.float32()),
            pa.field("length_ratio", pa.float32()),
            pa.field("challenge", pa.bool_(), nullable=False),
        ]
    ),
)

TABLES: dict[str, TableSpec] = {t.name: t for t in (SCANS, ODOM, TRUTH, POSES, LABELS, SAMPLES)}


def spec(name: str) -> TableSpec:
    """Return the spec of table ``name``."""
    return TABLES[name]


def schema_metadata(name: str, extra: Mapping[str, str] | None = None) -> dict[bytes, bytes]:
    """Key-value metadata to attach to a table ``name`` when writing it."""
    t = TABLES[name]
    md = {VERSION_KEY: t.version.encode(), TABLE_KEY: t.name.encode()}
    for k, v in (extra or {}).items():
        md[k.encode()] = v.encode()
    return md


def check_version(name: str, metadata: Mapping[bytes, bytes] | None, where: str) -> str:
    """Raise :class:`SchemaVersionError` unless ``metadata`` carries a compatible version.

    Compatible means the same table and the same major version.
    """
    t = TABLES[name]
    md = metadata or {}
    found = md.get(VERSION_KEY)
    if found is None:
        raise SchemaVersionError(
            f"{where}: no schema_version in the Parquet metadata, so it was not written by "
            f"this pipeline; rebuild it with '{t.rebuild}'"
        )
    version = found.decode()
    table = md.get(TABLE_KEY, t.name.encode()).decode()
    if table != t.name:
        raise SchemaVersionError(f"{where}: holds table '{table}', expected '{t.name}'")
    if int(version.split(".")[0]) != t.major:
        raise SchemaVersionError(
            f"{where}: {t.name} schema version {version} is incompatible with {t.version} "
            f"used by this release; rebuild it with '{t.rebuild}'"
        )
    return version
