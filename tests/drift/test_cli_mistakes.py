"""drift eval on a split without samples: one line, not an internal error (issue 15)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from typer.testing import CliRunner

from pipeline.errors import ExitCode

if TYPE_CHECKING:
    from pathlib import Path


def test_eval_of_an_empty_split_is_one_line_not_a_bug(tmp_path: Path, tiny_dataset: Path) -> None:
    import shutil

    import pyarrow.parquet as pq

    from drift.cli import app

    shards = tmp_path / "ds"
    shutil.copytree(tiny_dataset, shards)
    for f in (shards / "challenge").glob("*.parquet"):
        table = pq.read_table(f)
        pq.write_table(table.slice(0, 0), f)
    out = tmp_path / "m.json"
    result = CliRunner().invoke(
        app, ["eval", "line", str(shards), "--split", "challenge", "--out", str(out)]
    )
    assert result.exit_code == ExitCode.MISSING_DATA, result.output
    line = result.stderr.strip().splitlines()[-1]
    assert "challenge: the challenge split holds no samples; loosen the criteria" in line
