"""Training losses of §IV-D, all on (B, M, 2) trajectories in metres unless noted.

Every function returns the batch mean, so weights in params.yaml do not depend on B.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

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
        r_safe: safety radius of L_coll, metres.
        dtw_gamma: soft-DTW temperature.
        xi: ξ of L_smooth's denominator.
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

    def stage(self, stage: int) -> dict[str, float]:
        """Weights of curriculum ``stage`` 1 (imitation) or 2 (refinement)."""
        two = stage >= 2
        return {
            "simple": self.simple,
            "imit": self.imit,
            "smooth": self.smooth * (self.stage2_smooth_mult if two else 1.0),
            "coll": self.coll * (self.stage2_coll_mult if two else 1.0),
        }


def l_simple(x0_hat: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
    """x0-prediction MSE (the diffusion objective)."""
    return ((x0_hat - x0) ** 2).mean()


def hausdorff(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Hausdorff distance between waypoint sets, mean over the batch."""
    d = torch.cdist(a, b)
    return torch.maximum(d.amin(2).amax(1), d.amin(1).amax(1)).mean()


def soft_dtw(a: torch.Tensor, b: torch.Tensor, gamma: float = 0.1) -> torch.Tensor:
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
    return prev1[:, n].mean()


def endpoint(traj: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """‖ŵ_M − g‖², mean over the batch."""
    return ((traj[:, -1] - goal) ** 2).sum(-1).mean()


def l_imit(
    pred: torch.Tensor, gt: torch.Tensor, goal: torch.Tensor, gamma: float = 0.1
) -> torch.Tensor:
    """L_imit = Hausdorff + soft-DTW + endpoint (metres)."""
    return hausdorff(pred, gt) + soft_dtw(pred, gt, gamma) + endpoint(pred, goal)


def l_smooth(traj: torch.Tensor, xi: float = 1e-6) -> torch.Tensor:
    """mean(1 − cos(v_i, v_{i+1})) over successive segment vectors (origin prepended)."""
    full = torch.cat([traj.new_zeros(traj.shape[0], 1, 2), traj], dim=1)
    v = full[:, 1:] - full[:, :-1]
    num = (v[:, :-1] * v[:, 1:]).sum(-1)
    den = v[:, :-1].norm(dim=-1) * v[:, 1:].norm(dim=-1) + xi
    out: torch.Tensor = (1 - num / den).mean()
    return out


def l_coll(
    traj: torch.Tensor, obstacles: torch.Tensor, mask: torch.Tensor, r_safe: float = 0.3
) -> torch.Tensor:
    """Σ_{i,j} max(0, r_safe − ‖w_i − o_j‖)² over the real obstacle points, mean over B.

    Args:
        traj: (B, M, 2) waypoints.
        obstacles: (B, K, 3) obstacle points (only x, y are used: the plan is planar).
        mask: (B, K) bool, True for real points.
        r_safe: safety radius in metres.
    """
    d = torch.cdist(traj, obstacles[..., :2])  # B, M, K
    hinge = (r_safe - d).clamp_min(0.0) ** 2
    return (hinge * mask.unsqueeze(1)).sum(dim=(1, 2)).mean()
