"""README "Dataset format": its reading snippets (polars/pyarrow, duckdb, Hugging Face
``datasets``) run as written on a shards directory, and its column table names every
column of the samples schema (issue 15)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pytest

ROOT = Path(__file__).resolve().parents[2]


def _section() -> str:
    text = (ROOT / "README.md").read_text()
    return text.split("## Dataset format", 1)[1].split("\n## ", 1)[0]


def test_the_snippets_run_on_a_dataset(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The polars/pyarrow block, then the duckdb and Hugging Face one, in one scope."""
    blocks = re.findall(r"```python\n(.*?)```", _section(), re.DOTALL)
    assert len(blocks) == 2
    (tmp_path / "dataset").symlink_to(tiny_dataset)
    # Hugging Face's caches and its hub stay inside the test, offline
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.chdir(tmp_path)
    scope: dict[str, Any] = {}
    for code in blocks:
        exec(compile(code, "README.md", "exec"), scope)
    cloud, label, counts = scope["cloud"], scope["label"], scope["counts"]
    assert cloud.shape[1] == 3 and cloud.shape[0] > 0
    assert label.shape == (16, 2)
    assert set(counts) == {"train", "test", "challenge"}
    assert all(v > 0 for v in counts.values())
    assert scope["n_test"] == counts["test"]
    hf = scope["hf"]
    assert {s: hf[s].num_rows for s in hf} == counts
    row = hf["test"][0]
    assert len(row["lidar_xyz"]) % 3 == 0 and len(row["traj_gt"]) == 32


def test_the_column_table_names_every_column() -> None:
    from schemas.tables import spec

    table = _section()
    named = set(re.findall(r"`([a-z_]+)`", table))
    missing = [f.name for f in spec("samples").schema if f.name not in named]
    assert not missing, f"README Dataset format lacks columns {missing}"
