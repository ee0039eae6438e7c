"""Training losses of §IV-D, all on (B, M, 2) trajectories in metres unless noted.

Every function returns the batch mean, so weights in params.yaml do not depend on B; the
auxiliary ones take optional per-sample weights ``w`` (B,) (DRIFT weights them by the
noise level, ``LossWeights.aux_t_power``), and then return mean(w · value).

L_coll departs from the paper's waypoint-only form (docs/DECISIONS.md): PCR checks the
path every 5 cm, and 16 waypoints about 1 m apart let a plan cut through a post between
two of them at zero loss. Here the path (origin prepended) is densified every
``coll_step_m`` and each point pays the squared hinge of ``r_safe`` minus its distance to
the nearest obstacle point, summed along the path and scaled by the step: a line
integral of the violation, so the gradient pushes every part of a segment that runs
through an obstacle, with ``r_safe`` beyond the metric's radius as a margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from drift.models.base import FAR, far_padding

# Stands in for +inf in the soft-DTW table: finite, so logsumexp gradients stay 0, not NaN.
_BIG = 1e10


@dataclass
class LossWeights:
    """λ of every auxiliary loss, and the curriculum of §IV-D.

    Attributes:
        simple: weight of L_simple (x0 MSE, normalized units).
        imit: weight of L_imit (Hausdorff + soft-DTW + endpoint).
        smooth: weight of L_smooth in stage 1.
        coll: weight of L_coll in stage 1.
        stage2_smooth_mult: stage-2 multiplier of λ_smooth.
        stage2_coll_mult: stage-2 multiplier of λ_coll (paper: 3x).
        r_safe: safety radius of L_coll, metres (above ``metrics.collision_radius``: a
            margin).
        dtw_gamma: soft-DTW temperature.
        xi: ξ of L_smooth's denominator.
        coll_step_m: L_coll densifies the path every this many metres (None: waypoints
            only, the paper's form).
        aux_t_power: DRIFT weights imit/smooth/coll of a row by ᾱ_t to this power (0: the
            paper's equal weights).
        jerk: weight of L_jerk (not in the paper; 0 leaves it out): the mean squared third
            difference of the waypoints, what the jerk metric measures and L_smooth's
            turning angles do not (uneven spacing along a straight plan).
    """

    simple: float = 1.0
    imit: float = 1.0
    smooth: float = 0.1
    coll: float = 1.0
    stage2_smooth_mult: float = 2.0
    stage2_coll_mult: float = 3.0
    r_safe: float = 0.3
    dtw_gamma: float = 0.1
    xi: float = 1e-6
    coll_step_m: float | None = 0.1
    aux_t_power: float = 0.5
    jerk: float = 0.0

    def stage(self, stage: int) -> dict[str, float]:
        """Weights of curriculum ``stage`` 1 (imitation) or 2 (refinement)."""
        two = stage >= 2
        return {
            "simple": self.simple,
            "imit": self.imit,
            "smooth": self.smooth * (self.stage2_smooth_mult if two else 1.0),
            "coll": self.coll * (self.stage2_coll_mult if two else 1.0),
            "jerk": self.jerk,
        }


def l_simple(x0_hat: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
    """x0-prediction MSE (the diffusion objective)."""
    return ((x0_hat - x0) ** 2).mean()


def _mean(values: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
    """Batch mean of per-sample ``values`` (B,), weighted by ``w`` (B,) when given."""
    return values.mean() if w is None else (values * w).mean()


def hausdorff(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Symmetric Hausdorff distance between waypoint sets, mean over the batch."""
    d = torch.cdist(a, b)
    return _mean(torch.maximum(d.amin(2).amax(1), d.amin(1).amax(1)), w)


def soft_dtw(
    a: torch.Tensor, b: torch.Tensor, gamma: float = 0.1, w: torch.Tensor | None = None
) -> torch.Tensor:
    """Soft-DTW (Cuturi & Blondel 2017) on Euclidean point costs, mean over the batch.

    The DP runs over anti-diagonals (n + m − 1 steps), each vectorized over the batch and
    the diagonal, with no in-place writes so autograd sees a plain graph.
    """
    bsz, n, _ = a.shape
    m = b.shape[1]
    cost = torch.cdist(a, b)  # B, n, m
    big = cost.new_full((bsz, n + 1), _BIG)
    prev2 = big.clone()
    prev2[:, 0] = 0.0  # R[0, 0]
    prev1 = big  # diagonal 1: R[0,1], R[1,0]
    i = torch.arange(n + 1, device=a.device)
    for d in range(2, n + m + 1):
        j = d - i
        valid = (i >= 1) & (j >= 1) & (j <= m)
        ii = (i - 1).clamp(0, n - 1)
        jj = (j - 1).clamp(0, m - 1)
        c = cost[:, ii, jj]
        # R[i-1,j-1] = prev2[i-1]; R[i-1,j] = prev1[i-1]; R[i,j-1] = prev1[i]
        shift2 = torch.cat([prev2.new_full((bsz, 1), _BIG), prev2[:, :-1]], dim=1)
        shift1 = torch.cat([prev1.new_full((bsz, 1), _BIG), prev1[:, :-1]], dim=1)
        stack = torch.stack([shift2, shift1, prev1], dim=0)
        softmin = -gamma * torch.logsumexp(-stack / gamma, dim=0)
        cur = torch.where(valid.unsqueeze(0), c + softmin, torch.full_like(c, _BIG))
        prev2, prev1 = prev1, cur
    return _mean(prev1[:, n], w)


def endpoint(traj: torch.Tensor, goal: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """‖ŵ_M − g‖², mean over the batch."""
    return _mean(((traj[:, -1] - goal) ** 2).sum(-1), w)


def l_imit(
    pred: torch.Tensor,
    gt: torch.Tensor,
    goal: torch.Tensor,
    gamma: float = 0.1,
    w: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_imit = Hausdorff + soft-DTW + endpoint (metres)."""
    return hausdorff(pred, gt, w) + soft_dtw(pred, gt, gamma, w) + endpoint(pred, goal, w)


def l_smooth(traj: torch.Tensor, xi: float = 1e-6, w: torch.Tensor | None = None) -> torch.Tensor:
    """mean(1 − cos(v_i, v_{i+1})) over successive segment vectors (origin prepended)."""
    full = torch.cat([traj.new_zeros(traj.shape[0], 1, 2), traj], dim=1)
    v = full[:, 1:] - full[:, :-1]
    num = (v[:, :-1] * v[:, 1:]).sum(-1)
    den = v[:, :-1].norm(dim=-1) * v[:, 1:].norm(dim=-1) + xi
    return _mean((1 - num / den).mean(dim=1), w)


def l_jerk(traj: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared third difference of the waypoints, origin prepended (m²).

    Divided by dt³ it is the jerk that :func:`drift.metrics.jerk` scores; the metric's
    finite differences run over the same points.
    """
    full = torch.cat([traj.new_zeros(traj.shape[0], 1, 2), traj], dim=1)
    d3 = full[:, 3:] - 3 * full[:, 2:-1] + 3 * full[:, 1:-2] - full[:, :-3]
    return _mean(d3.square().sum(-1).mean(dim=1), w)


def densify_path(traj: torch.Tensor, step_m: float, max_seg_m: float = 2.0) -> torch.Tensor:
    """(B, M, 2) waypoints → (B, M·k + 1, 2) points along origin → w_1 → … → w_M.

    Each segment gets the same ``k = ceil(max_seg_m / step_m)`` points (fixed shapes, so
    it batches): for the ~1 m segments of a 15 m label that is one point per
    ``step_m / 2``; differentiable in the waypoints.
    """
    full = torch.cat([traj.new_zeros(traj.shape[0], 1, 2), traj], dim=1)
    k = max(1, math.ceil(max_seg_m / step_m))
    s = torch.arange(k, device=traj.device, dtype=traj.dtype) / k  # [0, 1)
    a, b = full[:, :-1], full[:, 1:]
    pts = a.unsqueeze(2) + s.view(1, 1, k, 1) * (b - a).unsqueeze(2)  # B, M, k, 2
    return torch.cat([pts.flatten(1, 2), full[:, -1:]], dim=1)


def l_coll(
    traj: torch.Tensor,
    obstacles: torch.Tensor,
    mask: torch.Tensor,
    r_safe: float = 0.3,
    step_m: float | None = None,
    w: torch.Tensor | None = None,
) -> torch.Tensor:
    """Collision loss, mean over B (module docstring).

    With ``step_m`` None, the paper's Σ_{i,j} max(0, r_safe − ‖w_i − o_j‖)² over the
    waypoints and every real obstacle point. With ``step_m``, Σ_p max(0, r_safe − d_p)² ·
    Δs over points p of the densified path, d_p the distance to the nearest real
    obstacle point and Δs the spacing between path points.

    Args:
        traj: (B, M, 2) waypoints.
        obstacles: (B, K, 3) obstacle points (only x, y are used: the plan is planar).
        mask: (B, K) bool, True for real points.
        r_safe: safety radius in metres.
        step_m: densification step (None: waypoints only).
        w: optional (B,) per-sample weights.
    """
    if step_m is None:
        d = torch.cdist(traj, obstacles[..., :2])  # B, M, K
        hinge = (r_safe - d).clamp_min(0.0) ** 2
        return _mean((hinge * mask.unsqueeze(1)).sum(dim=(1, 2)), w)
    pts = densify_path(traj, step_m)
    if obstacles.shape[1] == 0:
        return traj.sum() * 0.0
    # The nearest point is found without autograd (the (B, P, K) table is the cost), and
    # only the distance to it is differentiated: the gradient of a min is that of its
    # argmin, so this is the same loss and gradient as differentiating the whole table.
    # Padding points are moved far away before the table instead of masking the table:
    # cdist's entries depend on their own two points only, so the real entries are the
    # same, and a (B, P, K) masked copy was a fifth of a DRIFT training step.
    oxy = obstacles[..., :2]
    with torch.no_grad():
        d_min, arg = torch.cdist(pts, far_padding(oxy, mask)).min(dim=2)
        real = d_min < 0.5 * FAR  # False where a sample has no obstacle point
    near = torch.gather(oxy, 1, arg.unsqueeze(-1).expand(-1, -1, 2))  # B, P, 2
    nearest = torch.where(
        real,
        (pts - near).square().sum(-1).clamp_min(1e-12).sqrt(),
        torch.full_like(d_min, float("inf")),
    )
    hinge = (r_safe - nearest).clamp_min(0.0) ** 2
    seg = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1)
    ds = torch.cat([seg, seg[:, -1:]], dim=1).detach()
    return _mean((hinge * ds).sum(dim=1), w)
