"""The robot profile (robots/<name>.yaml): one place for a robot's facts, read by every stage."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from drift.metrics import MetricsConfig
from drift.train import train_config
from pipeline.config import from_section, load_params
from pipeline.errors import ExitCode, InputNotFoundError, ParamsError
from pipeline.geometry.register import RegisterConfig
from pipeline.grids.mapping import MapConfig
from pipeline.io.extract import ExtractConfig
from pipeline.robot import SHIPPED_ROBOTS, TARGETS, RobotProfile

ROOT = Path(__file__).resolve().parents[2]


def _params(tmp_path: Path, edit: Any = None, profile: dict[str, Any] | None = None) -> Path:
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    if profile is not None:
        (tmp_path / "robots").mkdir(exist_ok=True)
        (tmp_path / "robots" / "rover.yaml").write_text(yaml.safe_dump(profile))
        params["robot"] = "rover"
    if edit is not None:
        edit(params)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def test_the_shipped_profile_is_the_code_defaults() -> None:
    """husky_sim.yaml holds every field, at the values the stages' dataclasses default to."""
    data = yaml.safe_load((SHIPPED_ROBOTS / "husky_sim.yaml").read_text())
    fields = {f.name for f in dataclasses.fields(RobotProfile)}
    assert set(data) == fields
    data["height_band_m"] = tuple(data["height_band_m"])
    assert RobotProfile(**data) == RobotProfile()
    assert (ExtractConfig().tf_parent, ExtractConfig().tf_child) == ("odom", "base_link")
    assert RegisterConfig().min_range_m == MapConfig().min_range_m == data["lidar_min_range_m"]
    assert MapConfig().robot_radius_m == data["footprint_radius_m"]
    m = MetricsConfig()
    assert (m.collision_radius, (m.obstacle_z_min, m.obstacle_z_max)) == (
        data["collision_radius_m"],
        data["height_band_m"],
    )


def test_every_field_reaches_the_sections_that_use_it(tmp_path: Path) -> None:
    rover = {
        "name": "rover",
        "lidar_topic": "/ouster/points",
        "odom_topic": "/odom",
        "odom_frame": "map",
        "base_frame": "body",
        "lidar_frame": "os_sensor",
        "lidar_min_range_m": 0.6,
        "footprint_radius_m": 0.5,
        "collision_radius_m": 0.45,
        "height_band_m": [0.1, 0.9],
        "odometry": "lidar",
    }
    params = load_params(_params(tmp_path, profile=rover))
    ex = from_section(ExtractConfig, params["extract"])
    assert (ex.lidar_topic, ex.odom_topic, ex.tf_parent, ex.tf_child) == (
        "/ouster/points",
        "/odom",
        "map",
        "body",
    )
    reg = from_section(RegisterConfig, params["register"])
    assert (reg.base_frame, reg.lidar_frame, reg.min_range_m) == ("body", "os_sensor", 0.6)
    mp = from_section(MapConfig, params["map"])
    assert (mp.robot_radius_m, mp.min_range_m) == (0.5, 0.6)
    m = from_section(MetricsConfig, params["metrics"])
    assert (m.collision_radius, m.obstacle_z_min, m.obstacle_z_max) == (0.45, 0.1, 0.9)
    for preset in params["train"]["presets"]:
        data = train_config(params["train"], preset).data
        assert (data.obstacle_z_min, data.obstacle_z_max) == (0.1, 0.9), preset
    assert params["robot"]["odometry"] == "lidar"
    assert params["robot"]["path"] == str(tmp_path / "robots" / "rover.yaml")
    # every field of the table is one the profile has
    assert {t[0] for t in TARGETS} <= {f.name for f in dataclasses.fields(RobotProfile)}


def test_a_key_set_twice_is_refused_with_the_field_to_edit(tmp_path: Path) -> None:
    path = _params(tmp_path, lambda p: p["map"].update(robot_radius_m=0.4))
    with pytest.raises(ParamsError) as err:
        load_params(path)
    assert str(err.value) == (
        f"{path}: map.robot_radius_m: set by the robot profile "
        f"({SHIPPED_ROBOTS / 'husky_sim.yaml'}: footprint_radius_m); "
        "remove it here and edit the profile instead"
    )
    path = _params(
        tmp_path, lambda p: p["train"]["presets"]["quick"].update(data={"obstacle_z_min": 0.1})
    )
    with pytest.raises(ParamsError, match=r"train\.presets\.quick\.data\.obstacle_z_min: set by"):
        load_params(path)


def test_a_wrong_profile_names_its_file_and_field(tmp_path: Path) -> None:
    with pytest.raises(ParamsError, match=r"rover\.yaml\.footprint_radus_m: unknown key; did you"):
        load_params(_params(tmp_path, profile={"footprint_radus_m": 0.4}))
    with pytest.raises(
        ParamsError, match=r"rover\.yaml\.odometry: expected one of 'wheel', 'lidar'"
    ):
        load_params(_params(tmp_path, profile={"odometry": "gps"}))
    with pytest.raises(ParamsError, match=r"height_band_m must be \[low, high\]"):
        load_params(_params(tmp_path, profile={"height_band_m": [1.5, 0.2]}))
    path = _params(tmp_path, lambda p: p.update(robot="spot"))
    with pytest.raises(InputNotFoundError, match=r"robots/spot.yaml: robot profile not found"):
        load_params(path)


def test_a_copied_params_file_finds_the_shipped_profile(tmp_path: Path) -> None:
    """``robot: husky_sim`` beside no robots/ folder: the shipped profile, same values."""
    params = load_params(_params(tmp_path))
    assert params["robot"]["path"] == str(SHIPPED_ROBOTS / "husky_sim.yaml")
    assert params["map"]["robot_radius_m"] == 0.35


def test_without_a_robot_entry_the_sections_are_as_written(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"map": {"robot_radius_m": 0.5}}))
    params = load_params(path)
    assert params["map"]["robot_radius_m"] == 0.5 and "robot" not in params


def test_the_cli_exits_2_with_one_line_on_a_key_set_twice(tmp_path: Path) -> None:
    from pipeline.cli import app

    path = _params(tmp_path, lambda p: p["extract"].update(odom_topic="/odom"))
    result = CliRunner().invoke(
        app,
        ["extract", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "x"), "--params", str(path)],
    )
    assert result.exit_code == ExitCode.USAGE == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "extract.odom_topic: set by the robot profile" in lines[0]


OUSTER_MCAP = ROOT / ".." / "shared" / "data" / "real" / "pointcloudset-test-mcap" / "test.mcap"


def test_register_takes_its_motion_source_from_the_profile(tmp_path: Path) -> None:
    """The real Ouster MCAP has LiDAR and IMU only: with the shipped profile (wheel
    odometry) register refuses it; with a profile that says ``odometry: lidar`` it
    registers with KISS-ICP, with no --odometry flag."""
    from pipeline.cli import app

    runner = CliRunner()
    ex = tmp_path / "extract"
    assert runner.invoke(app, ["extract", str(OUSTER_MCAP), "--out", str(ex)]).exit_code == 0
    wheel = _params(tmp_path)
    plain = runner.invoke(
        app, ["register", str(ex), "--out", str(tmp_path / "r0"), "--params", str(wheel)]
    )
    assert plain.exit_code == ExitCode.MISSING_DATA and "no motion source" in plain.stderr
    lidar = _params(tmp_path, profile={"odometry": "lidar"})
    res = runner.invoke(
        app, ["register", str(ex), "--out", str(tmp_path / "r1"), "--params", str(lidar)]
    )
    assert res.exit_code == 0, res.stderr
    (bag,) = [p for p in (tmp_path / "r1").iterdir() if p.is_dir()]
    assert (bag / "lidar_odom.parquet").is_file()


@pytest.mark.parametrize(
    ("patterns", "used"),
    [
        (["data/sim/*.mcap"], True),
        (["./data/sim/world_000.bag", "logs/*.bag"], True),
        (["logs/*.bag"], False),
        (["data/simulated/*.bag"], False),
        ("data/sim/*.mcap", True),
        ([], True),
        (None, True),
    ],
)
def test_simulate_when_used_reads_the_bag_patterns(patterns: Any, used: bool) -> None:
    from pipeline.sim.commands import bags_read_from

    assert bags_read_from(patterns, Path("data/sim")) is used
