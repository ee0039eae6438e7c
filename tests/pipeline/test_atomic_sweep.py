"""Temps left by a killed writer are swept by the next write into the folder (issue 11)."""

from __future__ import annotations

import os
import subprocess
import sys
from typing import TYPE_CHECKING

from pipeline.atomic import atomic_dir, sweep_stale, write_text

if TYPE_CHECKING:
    from pathlib import Path

    import pytest


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_killed_writers_temps_go_and_a_live_writers_stay(tmp_path: Path) -> None:
    dead = _dead_pid()
    stale_dir = tmp_path / f".world_000.{dead}.k0_ubwi3.tmp"
    stale_dir.mkdir()
    (stale_dir / "scans.parquet").write_bytes(b"x" * 1000)
    stale_file = tmp_path / f".manifest.json.{dead}.abcd_123.tmp"
    stale_file.write_text("partial")
    stale_old = tmp_path / f".world_001.{dead}.old"
    stale_old.mkdir()
    live = tmp_path / f".other.json.{os.getppid()}.abcd_123.tmp"  # the test runner's parent
    live.write_text("being written")
    keep = tmp_path / ".hidden_but_ours"
    keep.write_text("not a temp")

    write_text(tmp_path / "a.json", "{}")

    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"a.json", live.name, keep.name}
    assert sweep_stale(tmp_path) == []


def test_atomic_dir_sweeps_too_and_leaves_no_temp(tmp_path: Path) -> None:
    dead = _dead_pid()
    (tmp_path / f".bag.{dead}.zz_zz_zz.tmp").mkdir()
    with atomic_dir(tmp_path / "bag") as tmp:
        (tmp / "f").write_text("1")
    with atomic_dir(tmp_path / "bag") as tmp:  # replace an existing folder
        (tmp / "f").write_text("2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]
    assert (tmp_path / "bag" / "f").read_text() == "2"


def test_outputs_get_the_umask_permissions_not_the_temp_files(tmp_path: Path) -> None:
    """tempfile makes 0600 files and 0700 folders; what lands under an output name has
    the mode a plain open()/mkdir() would give under the process's umask (issue 15)."""
    import os
    import stat

    from pipeline.atomic import _UMASK, atomic_dir, write_text

    write_text(tmp_path / "a.json", "{}\n")
    with atomic_dir(tmp_path / "out") as tmp:
        (tmp / "inner.txt").write_text("x")
    assert stat.S_IMODE(os.stat(tmp_path / "a.json").st_mode) == 0o666 & ~_UMASK
    assert stat.S_IMODE(os.stat(tmp_path / "out").st_mode) == 0o777 & ~_UMASK


def test_progress_prints_plain_lines_without_a_terminal(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """In a log (dvc repro, CI) rich shows nothing until the end; the progress bar then
    prints a line per task every few seconds and at completion, with the loss when the
    task carries one (issue 15)."""
    import pipeline.cliutil as cu

    monkeypatch.delenv("DRIFT_NO_PROGRESS", raising=False)
    monkeypatch.setattr(cu, "LOG_EVERY_S", 3600.0)
    with cu.progress() as bar:
        t = bar.add_task("train drift", total=3, loss=None)
        for i in range(3):
            bar.update(t, completed=i + 1, loss=0.5 / (i + 1))
    lines = capsys.readouterr().err.strip().splitlines()
    # the first update, then (within the hour) only the completion
    assert lines[0].startswith("train drift: 1/3, loss 0.5 (")
    assert lines[-1].startswith("train drift: 3/3, loss 0.1667 (") and len(lines) == 2
    # and rich itself draws nothing there: map printed a blank line per finished bar
    with cu.progress() as bar:
        bar.add_task("map ground", total=1)
    assert capsys.readouterr().err == ""
