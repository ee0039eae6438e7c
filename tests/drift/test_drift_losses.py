from __future__ import annotations

import numpy as np
import pytest
import torch

from drift import losses as L


def _line(n: int = 16, y: float = 0.0) -> torch.Tensor:
    x = torch.arange(1, n + 1, dtype=torch.float32)
    return torch.stack([x, torch.full_like(x, y)], dim=-1).unsqueeze(0)


def test_hausdorff_hand_case() -> None:
    a = _line()
    assert float(L.hausdorff(a, a)) == 0.0
    assert abs(float(L.hausdorff(a, _line(y=0.5))) - 0.5) < 1e-6
    b = a.clone()
    b[0, 7] += torch.tensor([0.0, 2.0])  # one outlier sets the distance
    assert abs(float(L.hausdorff(b, a)) - 2.0) < 1e-5


def _dtw(a: np.ndarray, b: np.ndarray) -> float:
    n, m = len(a), len(b)
    r = np.full((n + 1, m + 1), np.inf)
    r[0, 0] = 0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = np.linalg.norm(a[i - 1] - b[j - 1])
            r[i, j] = c + min(r[i - 1, j - 1], r[i - 1, j], r[i, j - 1])
    return float(r[n, m])


def test_soft_dtw_approaches_dtw() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(3, 16, 2, generator=g).cumsum(1)
    b = torch.randn(3, 12, 2, generator=g).cumsum(1)
    ref = np.mean([_dtw(x, y) for x, y in zip(a.numpy(), b.numpy(), strict=True)])
    got = float(L.soft_dtw(a, b, gamma=1e-3))
    assert abs(got - ref) < 0.05
    # soft-min lower-bounds the min, so a larger gamma gives a smaller value
    assert float(L.soft_dtw(a, b, gamma=1.0)) < got
    a.requires_grad_(True)
    L.soft_dtw(a, b, 0.1).backward()
    assert a.grad is not None and bool(torch.isfinite(a.grad).all())


def test_endpoint_smooth_coll() -> None:
    a = _line()
    goal = torch.tensor([[16.0, 3.0]])
    assert abs(float(L.endpoint(a, goal)) - 9.0) < 1e-6
    assert float(L.l_smooth(a)) < 1e-5  # a straight line has cos = 1 everywhere
    zig = a.clone()
    zig[0, 1::2, 1] = 1.0
    assert float(L.l_smooth(zig)) > 0.3
    obst = torch.tensor([[[3.0, 0.1, 0.5], [50.0, 0.0, 0.5], [8.0, 0.0, 0.5]]])
    mask = torch.tensor([[True, True, False]])
    # only waypoint (3, 0) is within 0.3 m of the real obstacle at (3, 0.1): (0.3-0.1)^2
    assert abs(float(L.l_coll(a, obst, mask, 0.3)) - 0.04) < 1e-6
    assert float(L.l_coll(a, obst, torch.zeros_like(mask), 0.3)) == 0.0


def test_curriculum_raises_coll_threefold() -> None:
    w = L.LossWeights(coll=0.5, smooth=0.1, stage2_coll_mult=3.0, stage2_smooth_mult=2.0)
    s1, s2 = w.stage(1), w.stage(2)
    assert s2["coll"] == 3 * s1["coll"] and s2["smooth"] == 2 * s1["smooth"]
    assert s1["imit"] == s2["imit"] and s1["simple"] == s2["simple"]


def test_l_jerk_is_the_metrics_jerk_squared_and_zero_on_even_spacing() -> None:
    from drift import metrics as M

    even = torch.stack([torch.arange(1, 17, dtype=torch.float32), torch.zeros(16)], -1)[None]
    assert float(L.l_jerk(even)) == 0.0
    # uneven spacing along the same straight line: no turning (L_smooth ~ 0), but jerk
    x = torch.cumsum(torch.tensor([1.0, 1.2] * 8), 0)
    uneven = torch.stack([x, torch.zeros(16)], -1)[None]
    assert float(L.l_smooth(uneven)) < 1e-6
    got = float(L.l_jerk(uneven))
    d3 = np.diff(M.with_origin(uneven.numpy()), n=3, axis=1)
    assert got == pytest.approx(float((d3**2).sum(-1).mean()), rel=1e-6)
    assert got > 0
    # its gradient evens the spacing out
    traj = uneven.clone().requires_grad_(True)
    L.l_jerk(traj).backward()
    stepped = traj.detach() - 0.05 * traj.grad
    assert float(L.l_jerk(stepped)) < got
    assert float(M.jerk(stepped.numpy(), 0.1)[0]) < float(M.jerk(uneven.numpy(), 0.1)[0])
