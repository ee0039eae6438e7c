from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode

REAL = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real"
SICK = REAL / "sick_scan_xd-rms-lms" / "rms_1xxx_lms_1xx_movement_off.bag"

runner = CliRunner()


def test_sick_bag_without_motion_is_refused_by_register_and_map(tmp_path: Path) -> None:
    extract = tmp_path / "extract"
    r = runner.invoke(app, ["extract", str(SICK), "--out", str(extract)])
    assert r.exit_code == 0, r.stderr
    (folder,) = [p for p in extract.iterdir() if p.is_dir() and not p.name.startswith(".")]
    for args in (
        ["register", str(extract), "--out", str(tmp_path / "register")],
        [
            "map",
            str(tmp_path / "register"),
            "--extract",
            str(extract),
            "--out",
            str(tmp_path / "map"),
        ],
    ):
        r = runner.invoke(app, args)
        assert r.exit_code == ExitCode.MISSING_DATA, (args[0], r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ")
        assert folder.name in lines[0] and "no motion source" in lines[0]
    assert not (tmp_path / "register").exists() and not (tmp_path / "map").exists()
