from __future__ import annotations

import json
from dataclasses import dataclass, field

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from pipeline import atomic
from pipeline.cliutil import handle_errors
from pipeline.config import from_section, load_params
from pipeline.errors import BagFormatError, ExitCode, InputNotFoundError, MissingDataError


def test_atomic_write_leaves_no_temp_on_failure(tmp_path) -> None:
    target = tmp_path / "out.json"
    atomic.write_json(target, {"a": 1})
    with pytest.raises(RuntimeError), atomic.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_atomic_dir_replaces_whole(tmp_path) -> None:
    target = tmp_path / "d"
    with atomic.atomic_dir(target) as tmp:
        (tmp / "a").write_text("1")
    with atomic.atomic_dir(target) as tmp:
        (tmp / "b").write_text("2")
    assert sorted(p.name for p in target.iterdir()) == ["b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_write_table_is_zstd(tmp_path) -> None:
    path = tmp_path / "t.parquet"
    atomic.write_table(path, pa.table({"x": [1, 2, 3]}))
    meta = pq.ParquetFile(path).metadata
    assert meta.row_group(0).column(0).compression == "ZSTD"


def test_params_hash_is_order_independent() -> None:
    assert atomic.params_hash({"a": 1, "b": 2}) == atomic.params_hash({"b": 2, "a": 1})
    assert atomic.params_hash({"a": 1}) != atomic.params_hash({"a": 2})


@dataclass
class _Inner:
    k: int = 3


@dataclass
class _Cfg:
    a: float = 1.0
    b: str = "x"
    inner: _Inner = field(default_factory=_Inner)


def test_from_section_builds_nested_and_skips_none_overrides() -> None:
    cfg = from_section(_Cfg, {"a": 2.0, "inner": {"k": 5}}, b=None)
    assert cfg == _Cfg(a=2.0, b="x", inner=_Inner(k=5))
    assert from_section(_Cfg, {"a": 2.0}, a=4.0).a == 4.0


def test_from_section_refuses_unknown_keys_unless_another_reader_takes_them() -> None:
    from pipeline.errors import ParamsError

    with pytest.raises(ParamsError, match=r"_Cfg\.zzz: unknown key; known: a, b, inner"):
        from_section(_Cfg, {"a": 2.0, "zzz": 1})
    assert from_section(_Cfg, {"a": 2.0, "zzz": 1}, other_keys=("zzz",)).a == 2.0
    with pytest.raises(ParamsError, match=r"_Cfg\.inner\.kk: unknown key; did you mean k\?"):
        from_section(_Cfg, {"inner": {"kk": 1}})


def test_load_params_errors(tmp_path) -> None:
    with pytest.raises(InputNotFoundError, match="params file not found"):
        load_params(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1,\n")
    with pytest.raises(BagFormatError, match="not valid YAML"):
        load_params(bad)


def test_handle_errors_gives_one_line_and_code() -> None:
    app = typer.Typer()

    @app.command()
    @handle_errors
    def boom(kind: str) -> None:
        if kind == "data":
            raise MissingDataError("log.bag: no PointCloud2 topic; topics: /a, /b")
        raise ValueError("unexpected")

    runner = CliRunner()
    res = runner.invoke(app, ["data"])
    assert res.exit_code == ExitCode.MISSING_DATA
    assert res.stderr.strip() == "error: log.bag: no PointCloud2 topic; topics: /a, /b"
    res = runner.invoke(app, ["other"])
    assert res.exit_code == 1
    assert "Traceback" not in res.stderr
    assert "internal error ValueError" in res.stderr


def test_drift_data_help_lists_stages() -> None:
    from pipeline.cli import app

    res = CliRunner().invoke(app, ["--help"])
    assert res.exit_code == 0, res.output
    for cmd in ("simulate", "extract", "register", "map", "label", "shard", "filter-challenge"):
        assert cmd in res.output
