"""The one implementation of the evaluation metrics (DESIGN §6); every model and report uses it.

Inputs are numpy arrays in the local frame, metres: predictions and ground truth
``(B, M, 2)``, goals ``(B, 2)``, and per-sample obstacle clouds (a list of ``(K_i, 3)``
arrays, already restricted to the obstacle height band).

- FDE = ‖ŵ_M − g‖.
- LF = 100 · len(τ̂) / len(τ), lengths including the origin → w_1 segment.
- Jerk = mean over samples of mean ‖Δ³ŵ‖ / dt³ (origin prepended), dt = ``metrics.dt``.
- PCR = % of samples whose path (origin prepended), densified every ``densify_m`` along its
  segments, comes within ``collision_radius`` of any obstacle point.
- ISR = % of samples that are collision-free and have FDE < ``success_fde_m``.
- Latency = median wall-clock seconds of one plan at batch 1.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.geometry.obstacles import ObstacleBand, path_hits
from pipeline.geometry.obstacles import densify as densify  # the PCR path sampling
from pipeline.geometry.obstacles import obstacle_mask as _obstacle_mask

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence


@dataclass
class MetricsConfig:
    """Metric constants (params.yaml ``metrics``).

    Attributes:
        dt: waypoint spacing in time for Jerk, seconds (the paper does not state it).
        collision_radius: a path closer than this to an obstacle point collides, metres.
        success_fde_m: FDE below this (and no collision) is a success.
        densify_m: spacing of the points a path is checked at.
        obstacle_z_min: lower edge of the obstacle height band, above the local ground.
        obstacle_z_max: upper edge of the obstacle height band, above the local ground.
        ground_cell_m: cell of the per-sample ground estimate (lowest point per cell).
        ground_window_cells: the ground under a cell is the lowest point within this many
            cells (odd), so that objects wider than a cell still have ground beneath them.
    """

    dt: float = 0.1
    collision_radius: float = 0.3
    success_fde_m: float = 0.5
    densify_m: float = 0.05
    obstacle_z_min: float = 0.2
    obstacle_z_max: float = 1.5
    ground_cell_m: float = 1.0
    ground_window_cells: int = 3


def with_origin(traj: np.ndarray) -> np.ndarray:
    """(B, M, 2) → (B, M+1, 2) with the robot's origin first."""
    traj = np.asarray(traj, dtype=np.float64)
    return np.concatenate([np.zeros_like(traj[:, :1]), traj], axis=1)


def fde(pred: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Final displacement ‖ŵ_M − g‖ per sample: (B,)."""
    out: np.ndarray = np.linalg.norm(np.asarray(pred)[:, -1] - np.asarray(goal), axis=-1)
    return out


def path_length(traj: np.ndarray) -> np.ndarray:
    """Arc length per sample including the origin → w_1 segment: (B,)."""
    full = with_origin(traj)
    out: np.ndarray = np.linalg.norm(np.diff(full, axis=1), axis=-1).sum(axis=1)
    return out


def length_factor(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """LF = 100 · len(τ̂)/len(τ) per sample (NaN where the GT has zero length)."""
    lg = path_length(gt)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(lg > 0, 100.0 * path_length(pred) / lg, np.nan)


def jerk(pred: np.ndarray, dt: float) -> np.ndarray:
    """Mean ‖Δ³ŵ‖/dt³ per sample, origin prepended: (B,)."""
    d3 = np.diff(with_origin(pred), n=3, axis=1)
    out: np.ndarray = np.linalg.norm(d3, axis=-1).mean(axis=1) / dt**3
    return out


def collisions(
    pred: np.ndarray, obstacles: Sequence[np.ndarray], radius: float, step: float = 0.05
) -> np.ndarray:
    """Per-sample bool: the densified path (origin prepended) passes within ``radius``."""
    full = with_origin(pred)
    out = np.zeros(len(full), dtype=bool)
    for i, (path, obst) in enumerate(zip(full, obstacles, strict=True)):
        if len(obst):
            out[i] = path_hits(path, np.asarray(obst).reshape(-1, 3)[:, :2], radius, step)
    return out


def band(cfg: MetricsConfig) -> ObstacleBand:
    """The obstacle band of ``cfg`` (shared with the label and shard stages)."""
    return ObstacleBand(
        cfg.obstacle_z_min, cfg.obstacle_z_max, cfg.ground_cell_m, cfg.ground_window_cells
    )


def obstacle_mask(xyz: np.ndarray, cfg: MetricsConfig) -> np.ndarray:
    """(N,) bool: points of one (N, 3) cloud inside the obstacle band above the ground.

    A band relative to ``base_link`` instead would count rising terrain ahead as
    obstacles (and dipping terrain hides low ones); the ground truth scored against such
    points collided in ~20 % of samples.
    """
    return _obstacle_mask(np.asarray(xyz).reshape(-1, 3), band(cfg))


def obstacle_band(xyz: np.ndarray, cfg: MetricsConfig) -> np.ndarray:
    """The points of one (N, 3) cloud inside the obstacle band (ground removed)."""
    xyz = np.asarray(xyz).reshape(-1, 3)
    return np.asarray(xyz[obstacle_mask(xyz, cfg)])


def per_sample(
    pred: np.ndarray,
    gt: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[np.ndarray],
    cfg: MetricsConfig | None = None,
) -> dict[str, np.ndarray]:
    """Per-sample values: fde, lf, jerk, collided, success."""
    cfg = cfg or MetricsConfig()
    f = fde(pred, goal)
    col = collisions(pred, obstacles, cfg.collision_radius, cfg.densify_m)
    return {
        "fde": f,
        "lf": length_factor(pred, gt),
        "jerk": jerk(pred, cfg.dt),
        "collided": col,
        "success": (~col) & (f < cfg.success_fde_m),
    }


def summarize(values: dict[str, np.ndarray], cfg: MetricsConfig | None = None) -> dict[str, Any]:
    """Aggregate :func:`per_sample` output into the metrics.json numbers."""
    cfg = cfg or MetricsConfig()
    n = len(values["fde"])
    if n == 0:
        raise ValueError("no samples to summarize")
    lf = values["lf"]
    return {
        "n": int(n),
        "FDE": float(np.mean(values["fde"])),
        "LF": float(np.nanmean(lf)) if np.isfinite(lf).any() else float("nan"),
        "LF_abs_dev": float(np.nanmean(np.abs(lf - 100.0)))
        if np.isfinite(lf).any()
        else float("nan"),
        "Jerk": float(np.mean(values["jerk"])),
        "jerk_dt": float(cfg.dt),
        "PCR": float(100.0 * np.mean(values["collided"])),
        "ISR": float(100.0 * np.mean(values["success"])),
    }


def evaluate(
    pred: np.ndarray,
    gt: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[np.ndarray],
    cfg: MetricsConfig | None = None,
) -> dict[str, Any]:
    """All aggregate metrics of predictions ``pred`` (see :func:`summarize`)."""
    return summarize(per_sample(pred, gt, goal, obstacles, cfg), cfg)


def straight_line(goal: np.ndarray, m: int = 16) -> np.ndarray:
    """M waypoints evenly spaced from the origin (excluded) to ``goal``: (B, M, 2)."""
    s = np.arange(1, m + 1, dtype=np.float64) / m
    return np.asarray(goal, dtype=np.float64)[:, None, :] * s[None, :, None]


def line_collides(
    goal: np.ndarray, obstacles: Sequence[np.ndarray], cfg: MetricsConfig, m: int = 16
) -> np.ndarray:
    """(B,) bool: whether the straight line of ``m`` waypoints to each goal collides (as
    for PCR). The split behind ``PCR_line_hits``, and the trainer's line-hit rows."""
    return collisions(straight_line(goal, m), obstacles, cfg.collision_radius, cfg.densify_m)


def against_straight_line(
    collided: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[np.ndarray],
    cfg: MetricsConfig | None = None,
    m: int = 16,
    line: np.ndarray | None = None,
) -> dict[str, float | None]:
    """Whether a planner steers around obstacles, or collides where going straight would.

    Splits the samples by whether the straight line to ``goal`` collides (as for PCR) and
    gives the planner's PCR in each part: ``line_PCR`` (the straight line's own PCR),
    ``PCR_line_hits`` (the planner's PCR where the line collides; 100 means it never
    avoids what the line hits) and ``PCR_line_clear`` (where the line is clear). None
    where a part is empty. ``line``: the :func:`line_collides` flags where the caller has
    them already.
    """
    cfg = cfg or MetricsConfig()
    line = line_collides(goal, obstacles, cfg, m) if line is None else np.asarray(line, bool)
    col = np.asarray(collided, dtype=bool)

    def pct(sel: np.ndarray) -> float | None:
        return float(100.0 * col[sel].mean()) if sel.any() else None

    return {
        "line_PCR": float(100.0 * line.mean()) if len(line) else None,
        "PCR_line_hits": pct(line),
        "PCR_line_clear": pct(~line),
    }


def sanity_ground_truth(
    gt: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[np.ndarray],
    cfg: MetricsConfig | None = None,
) -> dict[str, Any]:
    """DESIGN §6 check: the labels scored as predictions (expect PCR ≈ 0, ISR ≈ 100, FDE 0)."""
    return evaluate(gt, gt, goal, obstacles, cfg)


def sanity_straight_line(
    gt: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[np.ndarray],
    cfg: MetricsConfig | None = None,
) -> dict[str, Any]:
    """DESIGN §6 check: a straight line to goal_local (expect clearly worse PCR than GT)."""
    return evaluate(straight_line(goal, gt.shape[1]), gt, goal, obstacles, cfg)


def latency(plan: Callable[[], Any], runs: int = 20, warmup: int = 3) -> float:
    """Median wall-clock seconds of ``plan()`` (one batch-1 plan, encoder + all steps)."""
    for _ in range(warmup):
        plan()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        plan()
        times.append(time.perf_counter() - t0)
    return float(statistics.median(times))
