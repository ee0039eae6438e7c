"""The robot profile: the facts about one robot that several stages need.

A profile is a small YAML file, ``robots/<name>.yaml``, named by ``robot: <name>`` in
params.yaml. It holds what belongs to the robot rather than to a stage: its topics and
frames, its LiDAR (packet model, calibration, Ouster metadata, the range inside which the
LiDAR sees the robot's own body), where its motion comes from, its footprint and
collision radii, and the height band of what it can hit. The shipped ``husky_sim`` is the
simulated Husky with its VLP-16, which the defaults of every stage describe.

:func:`apply` writes each profile value into the params sections that use it (the table
:data:`TARGETS`), so every stage reads it through its own section and config dataclass,
as before. A value may live in one place only: a section that sets a key the profile
owns is refused, with the name of the profile field to edit instead.

``robot: NAME`` is looked up as ``robots/NAME.yaml`` beside the params file, then among
the shipped profiles, so a params.yaml copied elsewhere keeps its robot. A path (with a
``/`` or ending in ``.yaml``) is read as given, relative to the working directory.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pipeline.errors import InputNotFoundError, ParamsError

#: the shipped profiles (``robots/`` of the project)
SHIPPED_ROBOTS = Path(__file__).resolve().parents[1] / "robots"


@dataclass(frozen=True)
class RobotProfile:
    """One robot's facts (the shipped values: the simulated Husky with a VLP-16).

    Attributes:
        name: a label for reports.
        lidar_topic: PointCloud2 or packet topic; None lets extract auto-detect it.
        odom_topic: nav_msgs/Odometry or /tf topic; None auto-detects.
        odom_frame: parent frame of the motion edge when motion comes from TF.
        base_frame: the robot's body frame (child of the motion edge; registration's
            frame).
        lidar_frame: the LiDAR's frame; None takes the scans' header frame.
        lidar_model: Velodyne model of a packet bag (VLP16, VLP32C, ...); None reads it
            from the packets.
        calibration: Velodyne calibration YAML; None takes velodyne-decoder's for the model.
        sensor_metadata: Ouster sensor metadata JSON; None reads the bag's metadata topic.
        odometry: ``wheel`` (poses from the log's odometry or TF) or ``lidar`` (KISS-ICP on
            the scans, for logs with no odometry).
        lidar_min_range_m: returns nearer than this are the robot's own body (registration
            and mapping drop them).
        footprint_radius_m: half the robot's width: the floor of the map's inflation.
        collision_radius_m: a plan collides where an obstacle point lies within this of
            it (PCR, the A* labels' own-cloud check, the challenge criteria).
        height_band_m: ``[low, high]`` above the local ground: points in this band are
            obstacles to the robot (the metrics, and the obstacle points fed to training).
    """

    name: str = "husky_sim"
    lidar_topic: str | None = None
    odom_topic: str | None = None
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    lidar_frame: str | None = None
    lidar_model: str | None = None
    calibration: str | None = None
    sensor_metadata: str | None = None
    odometry: Literal["wheel", "lidar"] = "wheel"
    lidar_min_range_m: float = 1.0
    footprint_radius_m: float = 0.35
    collision_radius_m: float = 0.3
    height_band_m: tuple[float, float] = (0.2, 1.5)

    def __post_init__(self) -> None:
        band = self.height_band_m
        if len(band) != 2 or not band[0] < band[1]:
            raise ValueError(f"height_band_m must be [low, high] with low < high, got {band}")
        if self.collision_radius_m <= 0 or self.footprint_radius_m <= 0:
            raise ValueError("collision_radius_m and footprint_radius_m must be positive")


def _band(i: int) -> Any:
    return lambda p: float(p.height_band_m[i])


#: where each profile field lands in params.yaml: (section path, key, value of the profile)
TARGETS: tuple[tuple[str, tuple[str, ...], str, Any], ...] = (
    ("lidar_topic", ("extract",), "lidar_topic", lambda p: p.lidar_topic),
    ("odom_topic", ("extract",), "odom_topic", lambda p: p.odom_topic),
    ("odom_frame", ("extract",), "tf_parent", lambda p: p.odom_frame),
    ("base_frame", ("extract",), "tf_child", lambda p: p.base_frame),
    ("base_frame", ("register",), "base_frame", lambda p: p.base_frame),
    ("lidar_frame", ("register",), "lidar_frame", lambda p: p.lidar_frame),
    ("lidar_min_range_m", ("register",), "min_range_m", lambda p: p.lidar_min_range_m),
    ("lidar_min_range_m", ("map",), "min_range_m", lambda p: p.lidar_min_range_m),
    ("footprint_radius_m", ("map",), "robot_radius_m", lambda p: p.footprint_radius_m),
    ("collision_radius_m", ("metrics",), "collision_radius", lambda p: p.collision_radius_m),
    ("height_band_m", ("metrics",), "obstacle_z_min", _band(0)),
    ("height_band_m", ("metrics",), "obstacle_z_max", _band(1)),
    ("height_band_m", ("train", "data"), "obstacle_z_min", _band(0)),
    ("height_band_m", ("train", "data"), "obstacle_z_max", _band(1)),
)


def profile_path(name: str, params_file: Path | None) -> Path:
    """The file ``robot: name`` refers to (module docstring).

    Raises:
        InputNotFoundError: no such profile.
    """
    if "/" in name or name.endswith((".yaml", ".yml")):
        path = Path(name)
        if not path.is_file():
            raise InputNotFoundError(
                f"{path}: robot profile not found; fix 'robot:' in params.yaml "
                "(a name under robots/ or a path)"
            )
        return path
    here = (Path(params_file).parent if params_file is not None else Path()) / "robots"
    for folder in (here, SHIPPED_ROBOTS):
        candidate = folder / f"{name}.yaml"
        if candidate.is_file():
            return candidate
    known = sorted(p.stem for p in (*here.glob("*.yaml"), *SHIPPED_ROBOTS.glob("*.yaml")))
    raise InputNotFoundError(
        f"robots/{name}.yaml: robot profile not found (known: {', '.join(known) or 'none'}); "
        "write it (README 'Running on your own bags') or fix 'robot:' in params.yaml"
    )


def load(name: str, params_file: Path | None = None) -> tuple[RobotProfile, Path]:
    """The profile ``robot: name`` names, checked like a params section."""
    from pipeline.config import Section, from_section, read_mapping

    path = profile_path(name, params_file)
    data = read_mapping(path, "profile fields")
    if isinstance(data.get("height_band_m"), list):
        data["height_band_m"] = tuple(data["height_band_m"])
    return from_section(RobotProfile, Section(data, str(path))), path


def apply(params: dict[str, Any], params_file: Path | None) -> dict[str, Any]:
    """``params`` with the profile's values written into the sections that use them.

    The ``robot`` entry becomes the profile itself (a mapping of its fields, plus
    ``path``), for the commands that read a field as a flag's default (extract's packet
    options, register's ``--odometry``). Without a ``robot`` entry, ``params`` is returned
    as is: every key then keeps its section's value or its built-in default.

    Raises:
        ParamsError: a section sets a key that the profile owns.
    """
    from pipeline.config import Section

    name = params.get("robot")
    if name is None:
        return params
    if not isinstance(name, str):
        raise ParamsError(
            f"{params_file or 'params.yaml'}: robot: expected a profile name, got {name!r}"
        )
    profile, path = load(name, params_file)
    out = dict(params)
    for field, section_path, key, value in TARGETS:
        node = out
        where = str(params_file or "params.yaml") + ":"
        for part in section_path:
            where += f" {part}" if where.endswith(":") else f".{part}"
            child = node.get(part)
            child = Section(dict(child or {}), where)
            node[part] = child
            node = child
        if key in node:
            raise ParamsError(
                f"{where}.{key}: set by the robot profile ({path}: {field}); "
                "remove it here and edit the profile instead"
            )
        node[key] = value(profile)
    presets = (out.get("train") or {}).get("presets") or {}
    for pname, preset in presets.items():
        data = (preset or {}).get("data") or {}
        for key in ("obstacle_z_min", "obstacle_z_max"):
            if key in data:
                raise ParamsError(
                    f"{params_file or 'params.yaml'}: train.presets.{pname}.data.{key}: set by "
                    f"the robot profile ({path}: height_band_m); remove it here"
                )
    out["robot"] = Section({**dataclasses.asdict(profile), "path": str(path)}, str(path))
    return out
