"""Collision refinement: bend a finished plan away from the obstacle points the planner sees.

Covariant (CHOMP-style) gradient steps on the waypoints: the hinge cost of the densified
path's distance to the nearest obstacle cell of a per-sample distance field, with the
gradient preconditioned by the inverse of the path's second-difference metric, so that a
push on a few points becomes a smooth bend of the whole plan instead of a kink. The
origin and the last waypoint stay where they are (reaching the goal is the planner's
business). A pull back to the starting shape keeps the bend local to what is near.

A local gradient cannot find a way round from a path through the middle of an obstacle,
so the plan is also bent sideways by a few offsets first and the cheapest candidate
wins. The inputs are the planner's own (``batch["obstacles"]``, its cloud's obstacle
band), never the points a metric scores against: a scene-shuffled evaluation refines
against the wrong cloud. Not in the paper: ``drift eval --refine`` scores it as its own
row, and the straight line refined the same way is the reference it must beat
(docs/DECISIONS.md "Collision refinement").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from drift.losses import densify_path


@dataclass
class RefineConfig:
    """params.yaml ``eval.refinement`` (values chosen on the train split's validation part
    with ``bench/probe_guidance.py``).

    Attributes:
    scale: step size of the covariant update (0 turns refinement off).
    radius_m: hinge radius: the metric's collision radius plus a margin.
    iterations: gradient steps per application.
    step_m: densification of the path for the distance test.
    smooth: weight of the pull back to the starting plan's shape.
    reach_m: half-width of the distance field around the origin (a 15 m plan stays
        inside it).
    cell_m: cell of the distance field.
    offsets_m: sideways bends tried before the steps (the best candidate wins).
    select_deviation: weight of a candidate's squared distance from the plan.
    """

    scale: float = 3.0
    radius_m: float = 0.5
    iterations: int = 30
    step_m: float = 0.15
    smooth: float = 0.03
    reach_m: float = 18.0
    cell_m: float = 0.1
    offsets_m: tuple[float, ...] = (0.0, -1.0, 1.0, -2.0, 2.0, -4.0, 4.0)
    select_deviation: float = 0.01

    @property
    def enabled(self) -> bool:
        return self.scale > 0 and self.iterations > 0


def _second_difference_inverse(m: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """(m-1, m-1) inverse of KᵀK for the free waypoints w_1..w_{m-1} of the sequence
    0, w_1, …, w_m with both ends fixed (K: second differences)."""
    n = m + 1
    k = torch.zeros(n - 2, n, dtype=torch.float64)
    for i in range(n - 2):
        k[i, i], k[i, i + 1], k[i, i + 2] = 1.0, -2.0, 1.0
    free = k[:, 1:m]  # columns of w_1..w_{m-1}
    a = free.T @ free + 1e-6 * torch.eye(m - 1, dtype=torch.float64)
    inv: torch.Tensor = torch.linalg.inv(a)
    return (inv / inv.abs().max()).to(device=device, dtype=dtype)


def distance_fields(
    obstacles: torch.Tensor, mask: torch.Tensor, reach_m: float, cell_m: float
) -> torch.Tensor:
    """(B, 1, H, W) distance (m) from each cell of a square of half-width ``reach_m``
    (rounded up to whole cells) around the origin to the nearest cell holding an
    obstacle point (a large value where a sample has none). Rows are y, columns x, as
    :func:`torch.nn.functional.grid_sample` reads them."""
    from scipy.ndimage import distance_transform_edt

    n = math.ceil(2 * reach_m / cell_m)
    half = n * cell_m / 2
    xy = obstacles[..., :2].detach().cpu().numpy()
    keep = mask.detach().cpu().numpy()
    out = np.full((len(xy), 1, n, n), 4.0 * reach_m, dtype=np.float32)
    for b in range(len(xy)):
        ij = np.floor((xy[b][keep[b]] + half) / cell_m).astype(np.int64)
        ij = ij[((ij >= 0) & (ij < n)).all(axis=1)]
        if not len(ij):
            continue
        free = np.ones((n, n), dtype=bool)
        free[ij[:, 1], ij[:, 0]] = False
        out[b, 0] = distance_transform_edt(free, sampling=cell_m)
    return torch.from_numpy(out).to(device=obstacles.device, dtype=obstacles.dtype)


def collision_cost(
    traj: torch.Tensor, field: torch.Tensor, half_width_m: float, radius: float, step_m: float
) -> torch.Tensor:
    """(B,) Σ_p max(0, radius − d_p)² Δs over the path densified as L_coll densifies it
    (:func:`drift.losses.densify_path`, origin prepended), d_p read bilinearly from a
    :func:`distance_fields` ``field`` of half-width ``half_width_m``."""
    pts = densify_path(traj, step_m)
    seg = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1)
    ds = torch.cat([seg, seg[:, -1:]], dim=1)  # each point's share of the arc, as L_coll
    # cell centres lie at -w + (i + 0.5) cell: align_corners=False maps them exactly
    grid = (pts / half_width_m).unsqueeze(1)  # B, 1, P, 2 in [-1, 1]
    d = torch.nn.functional.grid_sample(
        field, grid, mode="bilinear", padding_mode="border", align_corners=False
    )[:, 0, 0]
    return ((radius - d).clamp_min(0.0) ** 2 * ds.detach()).sum(dim=1)


def _bent(traj: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """(B·C, M, 2): each plan bent sideways by each of the C ``offsets`` (m), a half sine
    bump across the line origin → last waypoint that leaves both ends in place."""
    b, m, _ = traj.shape
    end = traj[:, -1]
    normal = torch.stack([-end[:, 1], end[:, 0]], dim=1)
    normal = normal / normal.norm(dim=1, keepdim=True).clamp_min(1e-6)
    s = torch.arange(1, m + 1, device=traj.device, dtype=traj.dtype) / m
    bump = torch.sin(math.pi * s)  # M, 0 at the last waypoint
    shift = offsets.view(1, -1, 1, 1) * bump.view(1, 1, m, 1) * normal.view(b, 1, 1, 2)
    out: torch.Tensor = (traj.unsqueeze(1) + shift).flatten(0, 1)
    return out


def refine(
    traj: torch.Tensor, obstacles: torch.Tensor, mask: torch.Tensor, cfg: RefineConfig
) -> torch.Tensor:
    """``traj`` (B, M, 2) metres after ``cfg.iterations`` covariant steps away from the
    obstacle points (B, K, 3) where ``mask`` (B, K) is True.

    With several ``cfg.offsets_m``, each plan is also bent sideways by each offset before
    the steps (a way round on either side, which a local gradient cannot find from a
    path through the middle of an obstacle), and the candidate with the least collision
    cost plus ``cfg.select_deviation`` times its mean squared distance from ``traj`` wins.
    """
    if not cfg.enabled or traj.shape[1] < 2 or not bool(mask.any()):
        return traj
    field = distance_fields(obstacles, mask, cfg.reach_m, cfg.cell_m)
    half = field.shape[-1] * cfg.cell_m / 2
    b, m, _ = traj.shape
    offsets = torch.tensor(cfg.offsets_m or (0.0,), device=traj.device, dtype=traj.dtype)
    c = len(offsets)
    start = _bent(traj.detach(), offsets)  # B·C, M, 2
    fields = field.repeat_interleave(c, dim=0)
    inv = _second_difference_inverse(m, traj.device, traj.dtype)
    free = start[:, :-1].clone()
    last = start[:, -1:]
    with torch.enable_grad():
        for _ in range(cfg.iterations):
            free.requires_grad_(True)
            cur = torch.cat([free, last], dim=1)
            cost = collision_cost(cur, fields, half, cfg.radius_m, cfg.step_m).sum()
            (grad,) = torch.autograd.grad(cost, free)
            with torch.no_grad():
                step = torch.einsum("ij,bjc->bic", inv, grad)
                free = free - cfg.scale * step - cfg.smooth * (free - start[:, :-1])
    out = torch.cat([free.detach(), last], dim=1)
    if c == 1:
        return out
    coll = collision_cost(out, fields, half, cfg.radius_m, cfg.step_m).view(b, c)
    dev = ((out.view(b, c, m, 2) - traj.detach().unsqueeze(1)) ** 2).sum(-1).mean(-1)
    best = (coll + cfg.select_deviation * dev).argmin(dim=1)
    return out.view(b, c, m, 2)[torch.arange(b, device=traj.device), best]
