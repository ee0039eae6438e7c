"""kill -9 mid-stage, then a plain re-run: the same bytes as an uninterrupted run, and no
partial file under an output name (issue 11). Covers extract, the stage where stale
temp folders (full-size copies of scans.parquet) used to stay behind after a kill."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

BIN = Path(sys.executable).parent
ENV = {**os.environ, "DRIFT_NO_PROGRESS": "1"}


def _run(*args: str, cwd: Path) -> None:
    subprocess.run(
        [str(BIN / args[0]), *args[1:]], cwd=cwd, env=ENV, check=True, capture_output=True
    )


def _files(root: Path) -> dict[str, str]:
    """Every file under ``root`` (hidden ones included) by relative path → sha256."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("killbag")
    params = {"simulate": {"rate_hz": 5.0, "azimuth_step_deg": 0.4, "formats": ["mcap"]}}
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    _run("drift-data", "simulate", "--out", "sim", "--worlds", "1", "--duration-s", "20", cwd=root)
    return root


@pytest.mark.parametrize("kill_after_s", [0.7, 1.1, 1.5, 1.9])
def test_extract_killed_then_rerun_matches_an_uninterrupted_run(
    bag: Path, kill_after_s: float
) -> None:
    ref = bag / "ref"
    if not ref.exists():
        _run("drift-data", "extract", "sim/world_000.mcap", "--out", "ref", cwd=bag)
    expected = _files(ref)
    out = bag / "killed"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [str(BIN / "drift-data"), "extract", "sim/world_000.mcap", "--out", "killed"]
    proc = subprocess.Popen(
        cmd,
        cwd=bag,
        env=ENV,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(kill_after_s)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    # whatever lies under an output name is whole: byte-identical to the reference
    if out.exists():
        for name, digest in _files(out).items():
            if not any(part.startswith(".") for part in Path(name).parts):
                assert expected.get(name) == digest, f"partial file under an output name: {name}"
    _run("drift-data", "extract", "sim/world_000.mcap", "--out", "killed", cwd=bag)
    assert _files(out) == expected  # same names (no temps left), same bytes
