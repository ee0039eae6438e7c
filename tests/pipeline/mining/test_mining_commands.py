"""``drift-data filter-challenge`` on a fabricated dataset: counts, modes, flags, errors."""

from __future__ import annotations

import json
from itertools import combinations
from typing import TYPE_CHECKING

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner, Result

from pipeline.cli import app
from schemas import check_version

if TYPE_CHECKING:
    from pathlib import Path

runner = CliRunner()
OPS = {
    "width_m": ("<", 2.0),
    "clutter": (">", 0.15),
    "expert_jerk": (">", 5.0),
    "length_ratio": (">", 1.5),
}


def direct_flags(root: Path, thresholds: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """Criteria computed straight from the test shard with pyarrow + numpy."""
    t = pq.read_table(root / "test" / "part-00000.parquet")
    out = {}
    for m, (op, thr) in OPS.items():
        thr = (thresholds or {}).get(m, thr)
        v = np.asarray(t.column(m).to_numpy(zero_copy_only=False), dtype=np.float64)
        with np.errstate(invalid="ignore"):  # NaN (null) compares False, as in the command
            out[m] = v < thr if op == "<" else v > thr
    return out


def run(*args: str) -> Result:
    return runner.invoke(app, ["filter-challenge", *args])


def test_report_agrees_with_a_direct_count(dataset: Path, tmp_path: Path) -> None:
    report = tmp_path / "report"
    result = runner.invoke(
        app, ["filter-challenge", str(dataset), "--report", str(report / "challenge.json")]
    )
    assert result.exit_code == 0, result.output
    flags = direct_flags(dataset)
    summary = json.loads((report / "challenge.json").read_text())
    assert summary["split_size"] == 30
    for m, f in flags.items():
        assert summary["criteria"][m]["count"] == int(f.sum()) > 0
        assert summary["criteria"][m]["pct"] == pytest.approx(100 * f.mean(), abs=1e-3)
    for a, b in combinations(flags, 2):
        assert summary["overlaps"][f"{a}&{b}"] == int((flags[a] & flags[b]).sum())
    expected = np.any(np.stack(list(flags.values())), axis=0)
    assert summary["subset_size"] == int(expected.sum())
    assert summary["criteria"]["expert_jerk"]["missing"] == 4  # rows 6, 13, 20, 27 lack an expert
    # the subset on disk: same schema and metadata, split renamed, same rows as a polars count
    shard = dataset / "challenge" / "part-00000.parquet"
    check_version("samples", pq.read_schema(shard).metadata, str(shard))
    sub = pl.read_parquet(shard)
    assert sub.height == int(expected.sum())
    assert set(sub["split"]) == {"challenge"}
    test_ids = pl.read_parquet(dataset / "test").filter(pl.Series(expected))["sample_id"]
    assert sorted(sub["sample_id"]) == sorted(test_ids)
    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["counts"] == {"train": 24, "test": 30, "challenge": int(expected.sum())}
    md = (report / "challenge_report.md").read_text()
    assert f"**{int(expected.sum())}** samples" in md
    for m in OPS:
        png = (report / f"hist_{m}.png").read_bytes()
        assert png.startswith(b"\x89PNG")


def test_mode_all_and_threshold_flags(dataset: Path, tmp_path: Path) -> None:
    report = tmp_path / "r"
    result = run(str(dataset), "--mode", "all", "--report", str(report / "challenge.json"))
    assert result.exit_code == 0, result.output
    flags = direct_flags(dataset)
    expected_all = int(np.all(np.stack(list(flags.values())), axis=0).sum())
    assert expected_all == 1  # only row 0 meets all four
    assert pq.read_metadata(dataset / "challenge" / "part-00000.parquet").num_rows == expected_all
    summary = json.loads((report / "challenge.json").read_text())
    assert (summary["mode"], summary["subset_size"]) == ("all", expected_all)

    result = run(
        str(dataset),
        "--width-m",
        "1.0",
        "--clutter",
        "0.5",
        "--expert-jerk",
        "10",
        "--length-ratio",
        "1.05",
        "--report",
        str(report / "challenge.json"),
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((report / "challenge.json").read_text())
    over = {"width_m": 1.0, "clutter": 0.5, "expert_jerk": 10.0, "length_ratio": 1.05}
    flags = direct_flags(dataset, over)
    assert summary["thresholds"] == over
    assert {m: c["count"] for m, c in summary["criteria"].items()} == {
        m: int(f.sum()) for m, f in flags.items()
    }
    assert summary["criteria"]["length_ratio"]["count"] == 26  # every row with an expert
    assert summary["subset_size"] == 26


def test_thresholds_come_from_params(dataset: Path, tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("challenge:\n  width_m: 5.0\n  mode: all\n  split: train\n")
    report = tmp_path / "r"
    result = run(str(dataset), "--params", str(params), "--report", str(report / "challenge.json"))
    assert result.exit_code == 0, result.output
    summary = json.loads((report / "challenge.json").read_text())
    assert summary["split"] == "train" and summary["split_size"] == 24
    assert summary["criteria"]["width_m"]["count"] == 24
    # a flag beats params
    result = run(
        str(dataset),
        "--params",
        str(params),
        "--mode",
        "any",
        "--split",
        "test",
        "--report",
        str(report / "challenge.json"),
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((report / "challenge.json").read_text())
    assert summary["mode"] == "any" and summary["subset_size"] == 30


def test_errors_are_one_line_with_exit_codes(dataset: Path, tmp_path: Path) -> None:
    r = tmp_path / "r"
    result = run(str(tmp_path / "nope"), "--report", str(r / "challenge.json"))
    assert result.exit_code == 3
    assert len(result.stderr.strip().splitlines()) == 1
    assert "nope: dataset folder not found" in result.stderr
    # --split is a fixed choice, as in `drift eval`; the help and the error list it
    result = run(str(dataset), "--split", "val", "--report", str(r / "challenge.json"))
    assert result.exit_code == 2
    words = result.output.replace("│", " ").split()
    assert "'val'" in words and "'train'," in words and "'test'." in words
    params = tmp_path / "bad.yaml"
    params.write_text("challenge:\n  mode: most\n")
    result = run(str(dataset), "--params", str(params), "--report", str(r / "challenge.json"))
    assert result.exit_code == 4
    assert len(result.stderr.strip().splitlines()) == 1
    assert "challenge.mode 'most' is not one of any, all" in result.stderr
    result = run(str(dataset), "--mode", "most", "--report", str(r / "challenge.json"))
    assert result.exit_code == 2
    # a shard from an incompatible schema version says what to run
    shard = dataset / "test" / "part-00000.parquet"
    t = pq.read_table(shard)
    md = dict(t.schema.metadata)
    md[b"schema_version"] = b"2.0"
    pq.write_table(t.replace_schema_metadata(md), shard)
    result = run(str(dataset), "--report", str(r / "challenge.json"))
    assert result.exit_code == 7
    assert "rebuild it with 'drift-data shard --force'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (dataset / "challenge").exists()


def test_empty_subset_still_writes_a_readable_shard(dataset: Path, tmp_path: Path) -> None:
    result = run(
        str(dataset),
        "--width-m",
        "0",
        "--clutter",
        "1",
        "--expert-jerk",
        "1e9",
        "--length-ratio",
        "1e9",
        "--report",
        str(tmp_path / "r" / "challenge.json"),
    )
    assert result.exit_code == 0, result.output
    table = pq.read_table(dataset / "challenge" / "part-00000.parquet")
    assert table.num_rows == 0
    assert table.schema.field("traj_gt").type == pa.list_(pa.float32(), 32)


def test_no_update_info_leaves_meta_alone(dataset: Path, tmp_path: Path) -> None:
    info_file = dataset / "meta" / "info.json"
    before = info_file.read_bytes()
    result = run(
        str(dataset), "--no-update-info", "--report", str(tmp_path / "r" / "challenge.json")
    )
    assert result.exit_code == 0, result.output
    assert info_file.read_bytes() == before
    record = json.loads((dataset / "challenge" / "info.json").read_text())
    expected = int(np.any(np.stack(list(direct_flags(dataset).values())), axis=0).sum())
    assert record["count"] == expected
    assert record["source_split"] == "test" and record["mode"] == "any"
    assert record["shards"] == ["challenge/part-00000.parquet"]
    # the subset still validates: its count is read from challenge/info.json
    args = ["validate", str(dataset), "--min-test-places", "30"]  # a small fabricated set
    assert runner.invoke(app, args).exit_code == 0


def test_mining_the_challenge_split_is_refused(dataset: Path, tmp_path: Path) -> None:
    report = str(tmp_path / "r" / "challenge.json")
    result = run(str(dataset), "--split", "challenge", "--report", report)
    assert result.exit_code == 2
    assert not (tmp_path / "r").exists()
    # params can still name it: the stage refuses it with its own line
    params = tmp_path / "p.yaml"
    params.write_text("challenge:\n  split: challenge\n")
    result = run(str(dataset), "--params", str(params), "--report", report)
    assert result.exit_code == 2
    assert "would mine the subset out of itself" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_the_old_report_dir_flag_still_works_with_a_warning(dataset: Path, tmp_path: Path) -> None:
    result = run(str(dataset), "--report-dir", str(tmp_path / "old"))
    assert result.exit_code == 0, result.output
    assert "--report-dir DIR is now --report DIR/challenge.json" in result.stderr
    assert (tmp_path / "old" / "challenge.json").is_file()
    assert (tmp_path / "old" / "challenge_report.md").is_file()
    # both names for different files: a usage error before anything is written
    result = run(
        str(dataset), "--report-dir", str(tmp_path / "a"), "--report", str(tmp_path / "b.json")
    )
    assert result.exit_code == 2
    assert "pass --report DIR/challenge.json only" in result.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "b.json").exists()


def test_without_report_the_report_goes_beside_the_dataset(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """It went to reports/challenge/ under the current folder, which in a checkout
    overwrote the files that DVC tracks (issue 15)."""
    monkeypatch.chdir(tmp_path)
    result = run(str(dataset))
    assert result.exit_code == 0, result.output
    assert not (tmp_path / "reports").exists()
    report = dataset / "challenge" / "report"
    assert json.loads((report / "challenge.json").read_text())["split"] == "test"
    assert (report / "challenge_report.md").is_file()
    assert f"report in {report / 'challenge.json'}" in " ".join(result.stderr.split())
    # the subset still reads as shards, and a re-run replaces the folder whole
    assert [p.name for p in (dataset / "challenge").glob("*.parquet")] == ["part-00000.parquet"]
    assert run(str(dataset)).exit_code == 0
    assert (report / "challenge.json").is_file()
    args = ["validate", str(dataset), "--min-test-places", "30"]
    assert runner.invoke(app, args).exit_code == 0
