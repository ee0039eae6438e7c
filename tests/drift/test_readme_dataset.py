"""README "Dataset format": its reading snippet runs as written on a shards directory, and
its column table names every column of the samples schema (issue 15)."""

from __future__ import annotations

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _section() -> str:
    text = (ROOT / "README.md").read_text()
    return text.split("## Dataset format", 1)[1].split("\n## ", 1)[0]


def test_the_snippet_runs_on_a_dataset(tiny_dataset: Path, tmp_path: Path) -> None:
    code = re.search(r"```python\n(.*?)```", _section(), re.DOTALL)
    assert code is not None
    (tmp_path / "dataset").symlink_to(tiny_dataset)
    cwd = Path.cwd()
    os.chdir(tmp_path)
    try:
        scope: dict[str, object] = {}
        exec(compile(code.group(1), "README.md", "exec"), scope)
    finally:
        os.chdir(cwd)
    cloud, label, counts = scope["cloud"], scope["label"], scope["counts"]
    assert cloud.shape[1] == 3 and cloud.shape[0] > 0  # type: ignore[attr-defined]
    assert label.shape == (16, 2)  # type: ignore[attr-defined]
    assert set(counts) == {"train", "test", "challenge"}  # type: ignore[arg-type]
    assert all(v > 0 for v in counts.values())  # type: ignore[attr-defined]


def test_the_column_table_names_every_column() -> None:
    from schemas.tables import spec

    table = _section()
    named = set(re.findall(r"`([a-z_]+)`", table))
    missing = [f.name for f in spec("samples").schema if f.name not in named]
    assert not missing, f"README Dataset format lacks columns {missing}"
