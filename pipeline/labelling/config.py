"""Typed configuration of ``drift-data label`` (params.yaml sections ``label`` and ``split``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.errors import BagFormatError

SPLIT_BY = ("block", "bag")


@dataclass(frozen=True)
class LabelConfig:
    """The ``label`` section: anchors, goals and the A* label (DESIGN §4).

    Attributes:
        lidar_hz: anchor rate after resampling the scans (the paper's 3 Hz).
        scan_frames: LiDAR frames per sample (C_l), the anchor's scan and earlier ones.
        scan_history_s: the oldest frame may be at most this far before the anchor.
        vel_frames: velocity frames (C_v), newest last.
        vel_hz: rate of the velocity history.
        expert_jerk_hz: rate at which the driven path is resampled for the expert's jerk.
        odom_gap_periods: an odometry gap is a spacing above this many scan periods.
        horizon: waypoints per trajectory (H).
        max_arc_m: labels and expert segments are cut at this arc length.
        goals_per_anchor: goals (so samples) per anchor.
        train_goal_min_m: nearest allowed train goal (avoids degenerate labels).
        train_goal_max_m: train goals lie within this distance of the anchor.
        test_goal_min_m: test goals lie beyond this distance.
        test_goal_max_m: and within this cap.
        max_goal_tries: candidate draws per goal before giving up on it.
        anchors_per_search: consecutive anchors that share their goals and so one
            search per goal (1 = independent goals per anchor); each goal is shared
            by this many samples, so distinct goals are about 1 / this of all samples.
        search_landmarks: distance fields from this many landmarks (anchors spread
            along the drive) sharpen the A* heuristic (each costs one search of the
            map; speed only, labels are the same optimal paths; 0 = octile alone).
        snap_radius_m: an anchor whose cell is lethal starts from the nearest free
            cell within this radius (else it is dropped).
        pull_margin_m: string-pulling keeps this extra clearance from lethal cells, so
            the chords between the evenly resampled waypoints stay off them.
        seed: seeds goal sampling.
        scan_obstacles: plan on the map plus the obstacle points of each anchor's own
            sample cloud (the points PCR is scored against), so labels keep clear of them.
        plot_samples: labels drawn in labels.png.
    """

    lidar_hz: float = 3.0
    scan_frames: int = 3
    scan_history_s: float = 1.5
    vel_frames: int = 10
    vel_hz: float = 10.0
    expert_jerk_hz: float = 10.0
    odom_gap_periods: float = 1.5
    horizon: int = 16
    max_arc_m: float = 15.0
    goals_per_anchor: int = 3
    train_goal_min_m: float = 2.0
    train_goal_max_m: float = 60.0
    test_goal_min_m: float = 50.0
    test_goal_max_m: float = 100.0
    max_goal_tries: int = 200
    anchors_per_search: int = 3
    search_landmarks: int = 4
    snap_radius_m: float = 0.5
    pull_margin_m: float = 0.2
    seed: int = 0
    scan_obstacles: bool = True
    plot_samples: int = 8

    def __post_init__(self) -> None:
        positive = ("lidar_hz", "scan_history_s", "vel_hz", "max_arc_m", "odom_gap_periods")
        for name in positive:
            if not float(getattr(self, name)) > 0:
                raise BagFormatError(f"label.{name} must be > 0; fix params.yaml")
        for name in ("scan_frames", "vel_frames", "horizon", "goals_per_anchor"):
            if int(getattr(self, name)) < 1:
                raise BagFormatError(f"label.{name} must be >= 1; fix params.yaml")
        if int(self.anchors_per_search) < 1 or int(self.max_goal_tries) < 1:
            raise BagFormatError(
                "label.anchors_per_search and label.max_goal_tries must be >= 1; fix params.yaml"
            )
        if not 0 <= self.train_goal_min_m < self.train_goal_max_m:
            raise BagFormatError(
                "label: need 0 <= train_goal_min_m < train_goal_max_m; fix params.yaml"
            )
        if not 0 <= self.test_goal_min_m < self.test_goal_max_m:
            raise BagFormatError(
                "label: need 0 <= test_goal_min_m < test_goal_max_m; fix params.yaml"
            )

    @property
    def vel_history_s(self) -> float:
        """Time from the oldest velocity frame to the anchor."""
        return (self.vel_frames - 1) / self.vel_hz


@dataclass(frozen=True)
class SplitConfig:
    """The ``split`` section: spatially disjoint train/test (DESIGN §4).

    Attributes:
        by: ``block`` (square blocks of the odom frame) or ``bag`` (whole bags).
        block_m: block side in metres.
        test_fraction: share of blocks (or bags) held out, chosen by a seeded hash.
        test_bags: with ``by: bag``, bag ids or bag stems to hold out (overrides
            ``test_fraction``).
        ensure_both: when the hash leaves a bag with no test block (or no train
            block) among those its anchors visit, flip the visited block of the
            lowest (highest) hash, so a short log still feeds both splits.
        seed: seeds the hash.
    """

    by: str = "block"
    block_m: float = 50.0
    test_fraction: float = 0.25
    test_bags: list[str] = field(default_factory=list)
    ensure_both: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.by not in SPLIT_BY:
            raise BagFormatError(
                f"split.by '{self.by}' is not one of {', '.join(SPLIT_BY)}; fix params.yaml"
            )
        if not self.block_m > 0:
            raise BagFormatError("split.block_m must be > 0; fix params.yaml")
        if not 0.0 <= self.test_fraction <= 1.0:
            raise BagFormatError("split.test_fraction must be in [0, 1]; fix params.yaml")
