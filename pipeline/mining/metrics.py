"""Per-sample challenge metrics (DESIGN §5), computed from the map and the expert segment.

Every function takes the anchor pose ``(x, y, yaw)`` in the map (odom) frame and
trajectories in the anchor's local frame (x forward, y left, origin excluded), and
moves them into the map with that pose. All four metrics are vectorized over
waypoints, rays and cells.

Choices the design leaves open, written down here:

- ``width_m``: rays stop at occupied cells (``grid == 100``) of the un-inflated grid.
  Unknown cells (and cells off the grid) do not stop a ray unless
  ``unknown_blocks_width`` is set: an aggregated map can leave unknown gaps between
  LiDAR rings on open ground and in shadows, and counting those as walls would flag
  open fields as narrow. The path direction at a waypoint is the central difference of its
  neighbours (the origin counts as the point before ``w_1``).
- ``clutter``: a cell is inside the disc when its centre is; ``None`` when the disc
  holds no known cell.
- ``expert_jerk``: the origin at ``t = 0`` is prepended to the expert waypoints and the
  path is interpolated in time with a cubic spline (``jerk_interpolation``). Linear
  interpolation would turn every waypoint into a velocity step: a 5 m-radius arc
  driven at 1 m/s, whose true jerk is v³/r² = 0.04 m/s³, would score 3.8 m/s³, next
  to the 5.0 threshold; the spline gives 0.04. ``None`` with fewer than four samples.
- ``length_ratio``: the A* of the labeller (:mod:`pipeline.labelling.astar`) runs on
  the map's own cost and lethal grids and its path is string-pulled, as the label is.
  The search is bounded to paths up to ``REACH_FACTOR`` times the expert's length
  (a longer A* path means a ratio under 0.5, far from any threshold). ``None`` when
  an endpoint is off the map or lethal (an expert that brushed an obstacle ends
  inside the inflation), or no such path exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import BagFormatError
from pipeline.grids.occupancy_map import OCCUPIED, UNKNOWN

if TYPE_CHECKING:
    from pipeline.grids.occupancy_map import OccupancyMap

METRICS: tuple[str, ...] = ("width_m", "clutter", "expert_jerk", "length_ratio")
JERK_INTERPOLATIONS: tuple[str, ...] = ("cubic", "linear")
# length_ratio searches A* paths up to this multiple of the expert's arc length
REACH_FACTOR = 2.0
# width rays are sampled this often (in cells), so a span is measured to a quarter cell
RAY_STEP_CELLS = 0.25
# tangents shorter than this (m) have no direction
MIN_TANGENT_M = 1e-9


class Mode(StrEnum):
    """How the criteria combine into the ``challenge`` flag."""

    ANY = "any"
    ALL = "all"


@dataclass(frozen=True)
class Criterion:
    """One challenge criterion: ``metric op threshold`` (a null metric never fires)."""

    metric: str
    op: str  # "<" or ">"
    label: str

    def fires(self, value: float | None, threshold: float) -> bool:
        """Whether ``value`` meets the criterion (False for a missing or non-finite value)."""
        if value is None or not math.isfinite(value):
            return False
        return value < threshold if self.op == "<" else value > threshold


CRITERIA: tuple[Criterion, ...] = (
    Criterion("width_m", "<", "spatial constriction"),
    Criterion("clutter", ">", "high clutter"),
    Criterion("expert_jerk", ">", "high dynamics"),
    Criterion("length_ratio", ">", "topological complexity"),
)


@dataclass(frozen=True)
class ChallengeThresholds:
    """The ``challenge`` section of params.yaml: thresholds, mode, split and metric geometry.

    Attributes:
        width_m: flag when the traversable width is below this (m).
        clutter: flag when the occupied fraction of the disc is above this.
        expert_jerk: flag when the expert's mean jerk is above this (m/s³).
        length_ratio: flag when expert length / A* length is above this.
        mode: ``any`` or ``all`` criteria make a challenge sample.
        split: the split ``filter-challenge`` mines.
        clutter_radius_m: radius of the clutter disc around the robot.
        width_cap_m: cap on the clearance per side.
        jerk_hz: rate of the uniform-in-time resampling of the expert path.
        unknown_blocks_width: whether unknown cells stop the width rays.
        jerk_interpolation: ``cubic`` (spline) or ``linear`` resampling of the expert.
    """

    width_m: float = 2.0
    clutter: float = 0.15
    expert_jerk: float = 5.0
    length_ratio: float = 1.5
    mode: str = Mode.ANY.value
    split: str = "test"
    clutter_radius_m: float = 3.0
    width_cap_m: float = 10.0
    jerk_hz: float = 10.0
    unknown_blocks_width: bool = False
    jerk_interpolation: str = "cubic"

    def __post_init__(self) -> None:
        modes = [m.value for m in Mode]
        if self.mode not in modes:
            raise BagFormatError(
                f"challenge.mode '{self.mode}' is not one of {', '.join(modes)}; "
                "fix params.yaml or pass --mode"
            )
        if self.jerk_interpolation not in JERK_INTERPOLATIONS:
            raise BagFormatError(
                f"challenge.jerk_interpolation '{self.jerk_interpolation}' is not one of "
                f"{', '.join(JERK_INTERPOLATIONS)}; fix params.yaml"
            )
        for name in (*METRICS, "clutter_radius_m", "width_cap_m", "jerk_hz"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise BagFormatError(
                    f"challenge.{name} must be a finite number, got {value!r}; fix params.yaml"
                )
        for name in ("clutter_radius_m", "width_cap_m", "jerk_hz"):
            if getattr(self, name) <= 0:
                raise BagFormatError(f"challenge.{name} must be > 0; fix params.yaml")

    def threshold(self, metric: str) -> float:
        """The threshold of ``metric``."""
        return float(getattr(self, metric))

    def flags(self, values: dict[str, float | None]) -> dict[str, bool]:
        """Which criteria fire for one sample's metric values."""
        return {c.metric: c.fires(values.get(c.metric), self.threshold(c.metric)) for c in CRITERIA}

    def is_challenge(self, values: dict[str, float | None]) -> bool:
        """Whether the criteria, combined by ``mode``, make the sample a challenge sample."""
        fired = self.flags(values).values()
        return any(fired) if self.mode == Mode.ANY else all(fired)


def to_map(anchor_pose_xyyaw: np.ndarray, local_xy: np.ndarray) -> np.ndarray:
    """Move ``(…, 2)`` points from the anchor's local frame into the map frame."""
    x, y, yaw = (float(v) for v in np.asarray(anchor_pose_xyyaw, dtype=np.float64)[:3])
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(local_xy, dtype=np.float64)
    return np.stack([x + c * p[..., 0] - s * p[..., 1], y + s * p[..., 0] + c * p[..., 1]], -1)


def _blocked(occ: OccupancyMap, xy: np.ndarray, unknown_blocks: bool) -> np.ndarray:
    """Whether each world point lies in a blocking cell (off-grid counts as unknown)."""
    cells = occ.world_to_cell(xy)
    inside = occ.inside(cells)
    out = np.full(xy.shape[:-1], unknown_blocks, dtype=bool)
    values = occ.grid[cells[inside][:, 0], cells[inside][:, 1]]
    hit = values == OCCUPIED
    if unknown_blocks:
        hit |= values == UNKNOWN
    out[inside] = hit
    return out


def width_m(
    occ: OccupancyMap,
    anchor_pose_xyyaw: np.ndarray,
    traj_local: np.ndarray,
    *,
    cap_m: float = ChallengeThresholds.width_cap_m,
    unknown_blocks: bool = ChallengeThresholds.unknown_blocks_width,
) -> float | None:
    """Minimum over waypoints of left + right clearance perpendicular to the path.

    Args:
        occ: the map (its un-inflated ``grid`` is used).
        anchor_pose_xyyaw: (3,) anchor pose in the map frame.
        traj_local: (M, 2) waypoints in the local frame.
        cap_m: clearance cap per side.
        unknown_blocks: whether unknown cells stop a ray.

    Returns:
        The width in metres, or None for an empty or non-finite trajectory.
    """
    local = np.asarray(traj_local, dtype=np.float64).reshape(-1, 2)
    if len(local) == 0 or not np.isfinite(local).all():
        return None
    pose = np.asarray(anchor_pose_xyyaw, dtype=np.float64)
    pts = to_map(pose, local)
    path = np.vstack([pose[None, :2], pts])
    # central difference at w_1..w_{M-1}, backward difference at w_M
    ahead = np.vstack([path[2:], path[-1:]])
    behind = np.vstack([path[:-2], path[-2:-1]])
    tangent = ahead - behind
    norm = np.linalg.norm(tangent, axis=1)
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    # a stationary stretch has no direction: fall back to the robot's heading
    moving = norm[:, None] > MIN_TANGENT_M
    tangent = np.where(moving, tangent / np.maximum(norm, MIN_TANGENT_M)[:, None], heading)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)  # left of the path
    step = occ.resolution * RAY_STEP_CELLS
    dist = np.arange(0.0, cap_m + step / 2, step)
    sides = np.array([1.0, -1.0])
    rays = (
        pts[:, None, None, :]
        + sides[None, :, None, None] * normal[:, None, None, :] * dist[None, None, :, None]
    )  # (M, 2 sides, S, 2)
    blocked = _blocked(occ, rays, unknown_blocks)
    first = np.argmax(blocked, axis=-1)
    clearance = np.where(blocked.any(axis=-1), dist[first], cap_m)
    clearance = np.minimum(clearance, cap_m)
    return float(clearance.sum(axis=1).min())


def clutter(
    occ: OccupancyMap,
    anchor_pose_xyyaw: np.ndarray,
    *,
    radius_m: float = ChallengeThresholds.clutter_radius_m,
) -> float | None:
    """Occupied fraction of the known cells whose centres lie within ``radius_m`` of the robot.

    Returns:
        The fraction in [0, 1], or None when the disc holds no known cell.
    """
    xy = np.asarray(anchor_pose_xyyaw, dtype=np.float64)[:2]
    centre = occ.world_to_cell(xy)
    r = math.ceil(radius_m / occ.resolution) + 1
    h, w = occ.shape
    y0, y1 = max(int(centre[0]) - r, 0), min(int(centre[0]) + r + 1, h)
    x0, x1 = max(int(centre[1]) - r, 0), min(int(centre[1]) + r + 1, w)
    if y0 >= y1 or x0 >= x1:
        return None
    iy, ix = np.mgrid[y0:y1, x0:x1]
    world = occ.cell_to_world(np.stack([iy, ix], axis=-1))
    disc = np.sum((world - xy) ** 2, axis=-1) <= radius_m**2
    cells = occ.grid[y0:y1, x0:x1][disc]
    known = cells != UNKNOWN
    n_known = int(known.sum())
    if n_known == 0:
        return None
    return float((cells == OCCUPIED).sum() / n_known)


def expert_jerk(
    traj_expert_local: np.ndarray | None,
    expert_dt: np.ndarray | None,
    *,
    hz: float = ChallengeThresholds.jerk_hz,
    interpolation: str = ChallengeThresholds.jerk_interpolation,
) -> float | None:
    """Mean ‖Δ³p‖/dt³ of the expert path resampled uniformly in time at ``hz``.

    Args:
        traj_expert_local: (M, 2) expert waypoints (local frame) or None.
        expert_dt: (M,) seconds since the anchor of each waypoint, or None.
        hz: resampling rate.
        interpolation: ``cubic`` (a C² spline through the waypoints) or ``linear``.

    Returns:
        The jerk in m/s³, or None without an expert or with fewer than 4 samples.
    """
    if traj_expert_local is None or expert_dt is None:
        return None
    p = np.asarray(traj_expert_local, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(expert_dt, dtype=np.float64).reshape(-1)
    if len(p) != len(t) or len(p) == 0 or not (np.isfinite(p).all() and np.isfinite(t).all()):
        return None
    p = np.vstack([np.zeros((1, 2)), p])
    t = np.concatenate([[0.0], t])
    # interpolation needs strictly increasing times; drop samples that do not advance
    keep = np.concatenate([[True], np.diff(np.maximum.accumulate(t)) > 0])
    p, t = p[keep], t[keep]
    dt = 1.0 / hz
    tt = np.arange(0.0, t[-1] + dt * 1e-6, dt)
    if len(tt) < 4:
        return None
    if interpolation == "cubic" and len(t) >= 3:
        from scipy.interpolate import CubicSpline

        q = np.asarray(CubicSpline(t, p, axis=0)(tt), dtype=np.float64)
    else:
        q = np.stack([np.interp(tt, t, p[:, 0]), np.interp(tt, t, p[:, 1])], axis=1)
    d3 = np.diff(q, n=3, axis=0)
    return float(np.linalg.norm(d3, axis=1).mean() / dt**3)


def arc_length(traj_local: np.ndarray) -> float:
    """Length of the polyline origin → w_1 → … → w_M."""
    p = np.vstack([np.zeros((1, 2)), np.asarray(traj_local, dtype=np.float64).reshape(-1, 2)])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def astar_length_m(
    occ: OccupancyMap, start_xy: np.ndarray, goal_xy: np.ndarray, reach_m: float | None = None
) -> float | None:
    """Length of the label planner's path between two map points, or None if unreachable.

    The path is the labelling A* on the map's cost/lethal grids, string-pulled on the
    inflated grid as the label is (DESIGN §4), so the ratio compares like with like.

    Args:
        occ: the map.
        start_xy: (2,) start in the map frame.
        goal_xy: (2,) goal in the map frame.
        reach_m: when given, search only the endpoints' bounding box grown by this
            much. Every path no longer than ``reach_m`` lies inside it, so lengths up
            to ``reach_m`` are exact; a goal reachable only by a longer detour reads
            as unreachable. Without it the whole map may be searched.
    """
    from pipeline.labelling.astar import astar, path_length_m, string_pull

    cells = occ.world_to_cell(np.stack([start_xy, goal_xy]))
    if not occ.inside(cells).all():
        return None
    start = (int(cells[0, 0]), int(cells[0, 1]))
    goal = (int(cells[1, 0]), int(cells[1, 1]))
    cost, lethal = occ.cost, occ.lethal
    if reach_m is not None:
        # crop the arrays rather than pass a window: astar's own crop then starts small
        # and grows at most to this box, where a window would be searched whole
        grow = math.ceil(reach_m / occ.resolution) + 1
        h, w = occ.shape
        y0, x0 = (max(int(v) - grow, 0) for v in cells.min(axis=0))
        y1 = min(int(cells[:, 0].max()) + grow + 1, h)
        x1 = min(int(cells[:, 1].max()) + grow + 1, w)
        cost, lethal = cost[y0:y1, x0:x1], lethal[y0:y1, x0:x1]
        start, goal = (start[0] - y0, start[1] - x0), (goal[0] - y0, goal[1] - x0)
    path = astar(cost, lethal, start, goal)
    if path is None:
        return None
    return path_length_m(string_pull(path, lethal), occ.resolution)


def length_ratio(
    occ: OccupancyMap, anchor_pose_xyyaw: np.ndarray, traj_expert_local: np.ndarray | None
) -> float | None:
    """Expert arc length over the A* length between the anchor and the expert's end.

    Returns:
        The ratio, or None without an expert, when A* finds no path, or when the
        endpoints share a cell.
    """
    if traj_expert_local is None:
        return None
    local = np.asarray(traj_expert_local, dtype=np.float64).reshape(-1, 2)
    if len(local) == 0 or not np.isfinite(local).all():
        return None
    pose = np.asarray(anchor_pose_xyyaw, dtype=np.float64)
    end = to_map(pose, local[-1])
    expert_m = arc_length(local)
    # A* paths longer than REACH_FACTOR x the expert give a ratio below 1 / REACH_FACTOR,
    # far from any threshold: bounding the search there keeps dead ends cheap
    astar_m = astar_length_m(occ, pose[:2], end, reach_m=REACH_FACTOR * expert_m)
    if astar_m is None or astar_m <= 0:
        return None
    return expert_m / astar_m


def anchor_metrics(
    occ: OccupancyMap,
    anchor_pose_xyyaw: np.ndarray,
    traj_expert_local: np.ndarray | None,
    thresholds: ChallengeThresholds,
) -> dict[str, float | None]:
    """The metrics that depend on the anchor alone (not on the goal): clutter, length_ratio.

    Every goal of one anchor shares them, so callers with several goals per anchor
    compute them once and pass them to :func:`sample_metrics` as ``per_anchor``.
    """
    return {
        "clutter": clutter(occ, anchor_pose_xyyaw, radius_m=thresholds.clutter_radius_m),
        "length_ratio": length_ratio(occ, anchor_pose_xyyaw, traj_expert_local),
    }


def sample_metrics(
    occ: OccupancyMap,
    anchor_pose_xyyaw: np.ndarray,
    traj_gt_local: np.ndarray,
    traj_expert_local: np.ndarray | None,
    expert_dt: np.ndarray | None,
    thresholds: ChallengeThresholds,
    *,
    driven_jerk: float | None = None,
    per_anchor: dict[str, float | None] | None = None,
) -> dict[str, float | bool | None]:
    """All challenge metrics of one sample and its ``challenge`` flag.

    Args:
        occ: the bag's occupancy map.
        anchor_pose_xyyaw: (3,) anchor pose ``x, y, yaw`` in the map frame.
        traj_gt_local: (16, 2) A* label in the local frame.
        traj_expert_local: (16, 2) expert waypoints in the local frame, or None.
        expert_dt: (16,) times of the expert waypoints since the anchor, or None.
        thresholds: the challenge section.
        driven_jerk: the expert's jerk measured on the driven path at full rate (the
            labelling stage computes it from odometry); when given it is used as is,
            otherwise the jerk is estimated from the 16 expert waypoints, which smooths
            out swerves shorter than the waypoint spacing.
        per_anchor: :func:`anchor_metrics` of this anchor, when already computed.

    Returns:
        ``width_m``, ``clutter``, ``expert_jerk``, ``length_ratio`` (float or None) and
        ``challenge`` (bool: any criterion holds, the stored column of DESIGN §3;
        ``filter-challenge --mode all`` recombines the stored metrics).
    """
    shared = (
        per_anchor
        if per_anchor is not None
        else anchor_metrics(occ, anchor_pose_xyyaw, traj_expert_local, thresholds)
    )
    values: dict[str, float | None] = {
        "width_m": width_m(
            occ,
            anchor_pose_xyyaw,
            traj_gt_local,
            cap_m=thresholds.width_cap_m,
            unknown_blocks=thresholds.unknown_blocks_width,
        ),
        "clutter": shared["clutter"],
        "expert_jerk": driven_jerk
        if driven_jerk is not None
        else expert_jerk(
            traj_expert_local,
            expert_dt,
            hz=thresholds.jerk_hz,
            interpolation=thresholds.jerk_interpolation,
        ),
        "length_ratio": shared["length_ratio"],
    }
    out: dict[str, float | bool | None] = dict(values)
    out["challenge"] = any(thresholds.flags(values).values())
    return out
