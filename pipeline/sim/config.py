"""The simulator's typed configuration (params.yaml section ``simulate``).

Every knob of the simulated world, robot, LiDAR and odometry has its default
here, and only here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from pipeline.errors import ValidationError

# The four bag layouts one drive is written as.
FORMATS: tuple[str, ...] = ("bag", "ros2_sqlite3", "ros2_mcap", "mcap")


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a simulated dataset.

    The same config always gives byte-identical message payloads; the config's
    hash decides whether a re-run can skip.
    """

    seed: int = 7
    worlds: int = 2
    duration_s: float = 240.0
    formats: tuple[str, ...] = FORMATS
    # First header stamp of world 0; world i starts ``world_stride_s`` later, so
    # logs of different worlds never overlap in time.
    start_stamp_ns: int = 1_700_000_000_000_000_000
    world_stride_s: float = 10_000.0

    # --- world ---
    world_size_m: float = 100.0
    tile_m: float = 20.0
    resolution_m: float = 0.1
    ground_amplitude_m: float = 0.35
    ground_wavelength_m: tuple[float, float] = (25.0, 70.0)
    # height band in which an obstacle blocks the robot (the occupancy side file)
    band_low_m: float = 0.1
    band_high_m: float = 1.5
    trees_per_grove: int = 14
    scatter_objects: int = 15
    clutter_objects: int = 80
    passage_width_m: tuple[float, float] = (1.3, 1.9)
    doorway_width_m: tuple[float, float] = (1.3, 1.7)
    lintel_m: float = 2.1

    # --- robot (a Husky A200: 0.99 x 0.67 m; its rated 1.0 m/s top speed is raised to
    # 1.2 m/s so the operator's pace can span 0.3-1.2 m/s) ---
    robot_radius_m: float = 0.35
    max_speed_mps: float = 1.2
    cruise_speed_mps: float = 0.9  # used where a route carries no speed profile
    # the operator's pace: one cruise speed per stretch of route, drawn from the seed
    speed_range_mps: tuple[float, float] = (0.3, 1.2)
    speed_stretch_s: tuple[float, float] = (6.0, 18.0)  # how long one pace is held
    stops_per_100m: float = 1.5
    stop_s: tuple[float, float] = (1.0, 4.0)
    # chance that the next tile of the wander is one already seen (passed the other way),
    # per new tile since the last revisit
    revisit_prob: float = 0.3
    narrow_speed_mps: float = 0.5
    max_accel_mps2: float = 1.0
    max_decel_mps2: float = 1.5
    max_yaw_rate_rps: float = 2.0
    max_yaw_accel_rps2: float = 8.0
    lookahead_m: float = 0.7
    # extra clearance kept on top of the radius when planning the route
    route_margin_m: float = 0.08
    route_resolution_m: float = 0.2
    detour_prob: float = 0.35
    loop_prob: float = 0.2
    swerves_per_100m: float = 1.2
    swerve_length_m: float = 20.0  # long enough to fill a 15 m expert segment
    swerve_period_s: float = 1.2  # one left-right cycle of the operator's stick
    cmd_vel_hz: float = 20.0

    # --- odometry (/odometry/filtered); also the control and ground-truth rate ---
    odom_hz: float = 50.0
    odom_scale_sigma: float = 0.01  # wheel-slip scale error, per drive
    yaw_bias_sigma_rps: float = 0.0002  # initial gyro/yaw-rate bias
    yaw_bias_walk_rps_sqrt_s: float = 0.00001  # random walk of that bias
    odom_speed_noise_mps: float = 0.01
    odom_yaw_rate_noise_rps: float = 0.005

    # --- LiDAR (Velodyne VLP-16) ---
    rate_hz: float = 10.0
    rings: int = 16
    elevation_min_deg: float = -15.0
    elevation_max_deg: float = 15.0
    azimuth_step_deg: float = 0.2
    max_range_m: float = 100.0
    min_range_m: float = 0.5
    range_noise_m: float = 0.02
    dropout: float = 0.02
    far_dropout: float = 0.25  # extra dropout probability at max range, linear in range
    lidar_height_m: float = 0.6
    lidar_x_m: float = 0.1
    # 22-byte points as the ROS driver packs them; true gives the 32-byte padded layout
    padded_points: bool = False
    mcap_compression: str = "zstd"

    def __post_init__(self) -> None:
        # params.yaml gives lists; keep tuples so the config stays hashable and typed
        for name in (
            "formats",
            "ground_wavelength_m",
            "passage_width_m",
            "doorway_width_m",
            "speed_range_mps",
            "speed_stretch_s",
            "stop_s",
        ):
            value = getattr(self, name)
            if isinstance(value, str):
                value = tuple(v.strip() for v in value.split(",") if v.strip())
            if name != "formats":
                value = tuple(float(v) for v in value)
            object.__setattr__(self, name, tuple(value))
        # canonical order and no repeats, so equal requests hash equal
        known = [f for f in FORMATS if f in self.formats]
        object.__setattr__(
            self, "formats", (*known, *(f for f in self.formats if f not in FORMATS))
        )
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ValidationError` on values the simulator cannot honour."""
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise ValidationError(
                f"simulate.formats: unknown format(s) {bad or '(empty)'}; "
                f"choose from {','.join(FORMATS)}"
            )
        if self.worlds < 1:
            raise ValidationError("simulate.worlds must be >= 1")
        if self.duration_s <= 0:
            raise ValidationError("simulate.duration_s must be > 0 seconds")
        if not 0.05 <= self.azimuth_step_deg <= 2.0:
            raise ValidationError("simulate.azimuth_step_deg must lie in [0.05, 2.0] degrees")
        if self.rings < 2:
            raise ValidationError("simulate.rings must be >= 2")
        if self.mcap_compression not in ("zstd", "lz4", "none"):
            raise ValidationError("simulate.mcap_compression must be zstd, lz4 or none")
        lo, hi = self.speed_range_mps
        if not 0 < lo <= hi <= self.max_speed_mps:
            raise ValidationError(
                "simulate.speed_range_mps must be 0 < low <= high <= max_speed_mps"
            )
        if self.world_size_m < 2 * self.tile_m:
            raise ValidationError("simulate.world_size_m must hold at least 2x2 tiles")

    def hash_dict(self) -> dict[str, object]:
        """The fields that determine the output (used for the skip-if-unchanged hash)."""
        return dataclasses.asdict(self)

    @property
    def elevations_deg(self) -> tuple[float, ...]:
        step = (self.elevation_max_deg - self.elevation_min_deg) / (self.rings - 1)
        return tuple(self.elevation_min_deg + i * step for i in range(self.rings))


def world_stem(i: int) -> str:
    """The file stem of world ``i``: ``world_000``."""
    return f"world_{i:03d}"
