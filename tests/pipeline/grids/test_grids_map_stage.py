from __future__ import annotations

import functools
import json
from typing import TYPE_CHECKING

import numpy as np
import pytest
import yaml
from scene_factory import (
    Drive,
    odom_from_planar,
    simulated_drive,
    structured_scene,
    tf_static_entries,
    write_truth_layout,
)
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode, InputNotFoundError, MissingDataError
from pipeline.geometry.register import RegisterConfig, register_bag
from pipeline.grids.export import read_pgm
from pipeline.grids.mapping import MapConfig, build_map
from pipeline.grids.occupancy_map import OCCUPIED, OccupancyMap
from pipeline.io.extracted import ExtractFolder

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

runner = CliRunner()


@functools.cache
def _drive() -> Drive:
    return simulated_drive(n_scans=25, n_azimuth=600, speed=1.5)


def _odom(d: Drive) -> dict[str, np.ndarray]:
    return odom_from_planar(d.odom_stamps, d.odom_xyyaw)


def test_map_cli_chain_outputs_reports_and_skips_unchanged(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans, _odom(d), tf_static_entries())
    write_truth_layout(
        tmp_path / "truth" / "testbag.occupancy.npz",
        structured_scene(),
        (-30.0, -20.0),
        (400, 700),
        0.1,
    )
    reg, out = tmp_path / "register", tmp_path / "map"
    r = runner.invoke(app, ["register", str(folder.parent), "--out", str(reg)])
    assert r.exit_code == 0, r.stderr
    args = [
        "map",
        str(reg),
        "--extract",
        str(folder.parent),
        "--out",
        str(out),
        "--ground-truth",
        str(tmp_path / "truth"),
    ]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.stderr
    assert "precision" in r.stderr
    bag = out / folder.name
    assert sorted(p.name for p in bag.iterdir()) == [
        "occupancy.npz",
        "occupancy.pgm",
        "occupancy.png",
        "occupancy.yaml",
        "report.json",
    ]
    m = OccupancyMap.load(bag / "occupancy.npz")
    report = json.loads((bag / "report.json").read_text())
    assert report["cells"]["occupied"] == int((m.grid == OCCUPIED).sum()) > 100
    assert report["vs_truth"]["precision"] > 0.9 and report["vs_truth"]["recall"] > 0.7
    assert report["poses_with_free_space"] == 1.0
    assert m.inflation_m == 0.4 and m.resolution == pytest.approx(0.1)
    meta = yaml.safe_load((bag / "occupancy.yaml").read_text())
    assert read_pgm(bag / meta["image"]).shape == m.shape
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bags"][folder.name]["vs_truth"] == report["vs_truth"]

    stamp = (bag / "occupancy.npz").stat().st_mtime_ns
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and "unchanged, skipped" in again.stderr
    assert (bag / "occupancy.npz").stat().st_mtime_ns == stamp
    # new poses (register with different params) -> the map is rebuilt
    runner.invoke(app, ["register", str(folder.parent), "--out", str(reg), "--no-icp"])
    third = runner.invoke(app, args)
    assert third.exit_code == 0 and "mapped" in third.stderr


def test_map_refuses_folder_without_odometry(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:3], None, tf_static_entries())
    (tmp_path / "register").mkdir()
    with pytest.raises(MissingDataError, match=r"0123abcd_testbag: no motion source"):
        build_map(ExtractFolder(folder), tmp_path / "register", tmp_path / "map", MapConfig())
    r = runner.invoke(
        app,
        [
            "map",
            str(tmp_path / "register"),
            "--extract",
            str(folder.parent),
            "--out",
            str(tmp_path / "map"),
        ],
    )
    assert r.exit_code == ExitCode.MISSING_DATA
    assert (
        r.stderr.count("\n") == 1
        and r.stderr.startswith("error: ")
        and "no motion source" in r.stderr
    )
    assert not (tmp_path / "map").exists()


def test_map_refuses_all_empty_scans(extract_factory: Callable[..., Path], tmp_path: Path) -> None:
    d = _drive()
    folder = extract_factory(
        [(s, np.zeros((0, 3), np.float32)) for s, _ in d.scans[:3]], _odom(d), tf_static_entries()
    )
    (tmp_path / "register").mkdir()
    with pytest.raises(MissingDataError, match=r"all 3 scans are empty"):
        build_map(ExtractFolder(folder), tmp_path / "register", tmp_path / "map", MapConfig())
    r = runner.invoke(
        app,
        [
            "map",
            str(tmp_path / "register"),
            "--extract",
            str(folder.parent),
            "--out",
            str(tmp_path / "map"),
        ],
    )
    assert r.exit_code == ExitCode.MISSING_DATA and "all 3 scans are empty" in r.stderr


def test_map_refuses_unregistered_bag(extract_factory: Callable[..., Path], tmp_path: Path) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:3], _odom(d), tf_static_entries())
    (tmp_path / "register").mkdir()
    with pytest.raises(
        InputNotFoundError, match=r"no registered poses for extract folder .*0123abcd_testbag"
    ):
        build_map(ExtractFolder(folder), tmp_path / "register", tmp_path / "map", MapConfig())
    r = runner.invoke(app, ["map", str(tmp_path / "register"), "--extract", str(folder.parent)])
    assert r.exit_code == ExitCode.NOT_FOUND
    assert "no registered poses" in r.stderr and "run 'drift-data register" in r.stderr
    # a root that does not exist, or the extract root in its place: advice that fits
    r = runner.invoke(app, ["map", str(tmp_path / "nowhere"), "--extract", str(folder.parent)])
    assert r.exit_code == ExitCode.NOT_FOUND
    assert r.stderr.strip() == (
        f"error: {tmp_path / 'nowhere'}: no such folder; pass the output root of "
        "'drift-data register' (its --out)"
    )
    r = runner.invoke(app, ["map", str(folder.parent), "--extract", str(folder.parent)])
    assert r.exit_code == ExitCode.NOT_FOUND
    assert "holds extract folders, not registrations" in r.stderr
    assert "--out" not in r.stderr.split(";")[0]
    # register given a file inside an extract folder names the folder to pass
    scans = folder / "scans.parquet"
    r = runner.invoke(app, ["register", str(scans), "--out", str(tmp_path / "reg")])
    assert r.exit_code == ExitCode.NOT_FOUND
    assert f"{scans}: is a file, not an extract folder; pass the folder ({folder})" in r.stderr


def test_map_without_free_space_around_robot_is_an_error(
    extract_factory: Callable[..., Path], tmp_path: Path
) -> None:
    d = _drive()
    folder = extract_factory(d.scans[:6], _odom(d), tf_static_entries())
    register_bag(ExtractFolder(folder), tmp_path / "register", RegisterConfig(icp=False))
    params = tmp_path / "params.yaml"
    params.write_text(
        "map:\n  inflation_m: 60.0\n"
    )  # everything within 60 m of the walls is lethal
    r = runner.invoke(
        app,
        [
            "map",
            str(tmp_path / "register"),
            "--extract",
            str(folder.parent),
            "--out",
            str(tmp_path / "map"),
            "--params",
            str(params),
        ],
    )
    assert r.exit_code == ExitCode.MISSING_DATA
    assert "no free (non-lethal) cell within 1.0 m of any robot pose" in r.stderr
    assert not (tmp_path / "map" / folder.name).exists()
