from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from schemas import TABLES, SchemaVersionError, check_version, schema_metadata


@pytest.mark.parametrize("name", sorted(TABLES))
def test_metadata_round_trip_is_accepted(name: str, tmp_path) -> None:
    spec = TABLES[name]
    table = spec.schema.empty_table().replace_schema_metadata(schema_metadata(name))
    path = tmp_path / f"{name}.parquet"
    pq.write_table(table, path)
    md = pq.ParquetFile(path).schema_arrow.metadata
    assert check_version(name, md, str(path)) == spec.version


def test_missing_version_says_what_to_run() -> None:
    with pytest.raises(SchemaVersionError, match=r"no schema_version.*drift-data shard"):
        check_version("samples", {}, "x.parquet")


def test_major_mismatch_is_refused_minor_is_not() -> None:
    md = schema_metadata("scans")
    md[b"schema_version"] = b"1.7"
    assert check_version("scans", md, "s.parquet") == "1.7"
    md[b"schema_version"] = b"2.0"
    with pytest.raises(SchemaVersionError, match=r"2\.0 is incompatible.*drift-data extract"):
        check_version("scans", md, "s.parquet")


def test_wrong_table_is_refused() -> None:
    with pytest.raises(SchemaVersionError, match="holds table 'odom'"):
        check_version("scans", schema_metadata("odom"), "o.parquet")


def test_sample_schema_has_design_columns() -> None:
    names = set(TABLES["samples"].schema.names)
    design = {
        "sample_id", "bag_id", "stamp_ns", "split", "lidar_xyz", "lidar_frame", "vel_hist",
        "goal_far", "goal_local", "traj_gt", "traj_expert", "expert_dt", "width_m", "clutter",
        "expert_jerk", "length_ratio", "challenge",
    }  # fmt: skip
    assert design <= names
    assert TABLES["samples"].schema.field("traj_gt").type == pa.list_(pa.float32(), 32)
