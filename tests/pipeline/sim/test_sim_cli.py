from __future__ import annotations

from typing import TYPE_CHECKING

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode

if TYPE_CHECKING:
    from pathlib import Path


@pytest.fixture(autouse=True)
def _quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DRIFT_NO_PROGRESS", "1")


def test_simulate_writes_requested_formats_and_prints_paths(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("simulate:\n  seed: 5\n  worlds: 2\n  duration_s: 100.0\n")
    out = tmp_path / "sim"
    args = ["simulate", "--out", str(out), "--params", str(params), "--worlds", "1"]
    args += ["--duration-s", "0.5", "--formats", "mcap,bag"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    lines = result.stdout.strip().splitlines()
    assert lines == [str(out / "world_000.bag"), str(out / "world_000.mcap")]
    assert (out / "truth" / "world_000.truth.parquet").exists()
    assert "2 bag(s)" in result.stderr
    # the params file's duration was overridden by the flag: 0.5 s gives 5 sweeps
    import json

    manifest = json.loads((out / "sim_manifest.json").read_text())
    assert manifest["config"]["seed"] == 5
    assert manifest["worlds"][0]["message_counts"]["/velodyne_points"] == 5
    # another duration into the same folder: refused in one line, then --force replaces it
    shorter = [a if a != "0.5" else "0.3" for a in args]
    result = CliRunner().invoke(app, shorter)
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        f"error: {out}: holds the bags of another simulation (duration_s 0.5 -> 0.3); pass "
        "--force to replace them, or --out a new folder"
    ]
    assert CliRunner().invoke(app, [*shorter, "--force"]).exit_code == 0


def test_simulate_outputs_hold_no_timings_and_repeat_byte_for_byte(tmp_path: Path) -> None:
    """Timings go to --report, never into the bag folder, so a second run writes the same
    bytes (DVC hashes data/sim, and a timing there would re-run the whole chain)."""
    import hashlib
    import json

    def digests(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    runs = []
    for name in ("a", "b"):
        out, report = tmp_path / name, tmp_path / f"{name}.json"
        args = ["simulate", "--out", str(out), "--worlds", "1", "--duration-s", "0.5"]
        args += ["--formats", "mcap", "--seed", "3", "--report", str(report)]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
        timings = json.loads(report.read_text())
        assert timings["worlds"]["world_000"]["seconds"]["total"] > 0
        assert "seconds" not in (out / "sim_manifest.json").read_text()
        runs.append(digests(out))
    assert runs[0] == runs[1]
    # a run that finds its outputs up to date says so in the report
    again = tmp_path / "again.json"
    args = ["simulate", "--out", str(tmp_path / "a"), "--worlds", "1", "--duration-s", "0.5"]
    args += ["--formats", "mcap", "--seed", "3", "--report", str(again)]
    assert CliRunner().invoke(app, args).exit_code == 0
    assert json.loads(again.read_text())["up_to_date"] is True


def test_unknown_format_is_a_clean_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path), "--formats", "bag,zip"])
    assert result.exit_code == ExitCode.INVALID
    assert result.stderr.startswith("error: simulate.formats: unknown format")
    assert "Traceback" not in result.output


def test_missing_params_file_is_a_clean_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["simulate", "--params", str(tmp_path / "nope.yaml")])
    assert result.exit_code == ExitCode.NOT_FOUND
    assert "params file not found" in result.stderr


def test_a_simulate_killed_while_writing_its_bag_reruns_to_the_same_bytes(
    tmp_path: Path,
) -> None:
    """kill -9 while the bag is being written leaves its staging folder; the plain re-run
    sweeps it (the folder carries the dead writer's pid) and writes the same files as an
    uninterrupted run."""
    import hashlib
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path as _Path

    def digests(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    base = ["--worlds", "1", "--duration-s", "6", "--formats", "mcap", "--seed", "3"]
    ref = tmp_path / "ref"
    assert CliRunner().invoke(app, ["simulate", "--out", str(ref), *base]).exit_code == 0
    out = tmp_path / "killed"
    exe = _Path(sys.executable).parent / "drift-data"
    proc = subprocess.Popen(
        [str(exe), "simulate", "--out", str(out), *base],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    staging: list[_Path] = []
    deadline = time.monotonic() + 120
    while not staging and proc.poll() is None and time.monotonic() < deadline:
        # the staging folder, once the bag inside it has bytes
        staging = [d for d in out.glob(".world_000.*.tmp") if any(d.glob("*.mcap"))]
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert staging, "the bag's staging folder never appeared before the process ended"
    assert staging[0].exists() and not (out / "world_000.mcap").exists()
    result = CliRunner().invoke(app, ["simulate", "--out", str(out), *base])
    assert result.exit_code == 0, result.output
    assert digests(out) == digests(ref)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in ref.iterdir())
