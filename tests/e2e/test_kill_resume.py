"""kill -9 mid-stage, then a plain re-run: the same bytes as an uninterrupted run, and no
partial file under an output name (issue 11). Covers the bag-to-shards stages on one
short simulated bag; extract is where stale temp folders (full-size copies of
scans.parquet) used to stay behind after a kill."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

BIN = Path(sys.executable).parent
ENV = {**os.environ, "DRIFT_NO_PROGRESS": "1", "COLUMNS": "300"}

#: stage -> its command line, {out} its output folder; each reads the reference outputs
#: of the stages before it. The summaries and reports that carry wall-clock timings go
#: to {report}, outside the outputs, as in dvc.yaml
STAGES = {
    "extract": "extract sim/world_000.mcap --out {out}",
    "register": "register ref/extract --out {out} --report {report}",
    "map": "map ref/register --extract ref/extract --out {out} --report {report}",
    "label": "label ref/extract --register ref/register --map ref/map --out {out} "
    "--report {report}",
    "shard": "shard ref/label --extract ref/extract --register ref/register --map ref/map "
    "--out {out}",
}


def _argv(stage: str, out: str) -> list[str]:
    report = f"reports/{out.replace('/', '_')}.json"
    return [str(BIN / "drift-data"), *STAGES[stage].format(out=out, report=report).split()]


def _run(argv: list[str], cwd: Path) -> str:
    done = subprocess.run(argv, cwd=cwd, env=ENV, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stderr


def _files(root: Path) -> dict[str, str]:
    """Every file under ``root`` (hidden ones included) by relative path → sha256."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s simulated bag and every stage's uninterrupted output under ref/."""
    root = tmp_path_factory.mktemp("kill")
    params = {
        "simulate": {"rate_hz": 5.0, "azimuth_step_deg": 0.4, "formats": ["mcap"]},
        "split": {"block_m": 4.0},
    }
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    sim = ["simulate", "--out", "sim", "--worlds", "1", "--duration-s", "20"]
    _run([str(BIN / "drift-data"), *sim], root)
    for stage in STAGES:
        _run(_argv(stage, f"ref/{stage}"), root)
    return root


@pytest.mark.parametrize("kill_after_s", [0.9, 1.5, 2.4])
@pytest.mark.parametrize("stage", list(STAGES))
def test_a_killed_stage_rerun_matches_an_uninterrupted_run(
    chain: Path, stage: str, kill_after_s: float
) -> None:
    expected = _files(chain / "ref" / stage)
    name = f"killed/{stage}-{kill_after_s}"  # one folder per case
    out = chain / name
    proc = subprocess.Popen(
        _argv(stage, name),
        cwd=chain,
        env=ENV,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(kill_after_s)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    left = sorted(os.listdir(out)) if out.exists() else []
    # whatever lies under an output name is whole: byte-identical to the reference
    for rel, digest in (_files(out) if out.exists() else {}).items():
        if not any(part.startswith(".") for part in Path(rel).parts):
            assert expected.get(rel) == digest, f"partial file under an output name: {rel}"
    said = _run(_argv(stage, name), chain)
    # same names (no temps left), same bytes
    assert _files(out) == expected, f"after the kill: {left}; the re-run said: {said}"
