"""DDPM with a cosine schedule, trained by x0-prediction; DDPM and DDIM samplers.

Generic over any x0-predicting callable ``fn(x_t: B,16,2, t: B) -> x0_hat: B,16,2`` in
normalized units, so DRIFT's GTGRU, the U-Net ablation and the DTG baseline share it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn

if TYPE_CHECKING:
    from collections.abc import Callable

    X0Fn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

SAMPLERS = ("ddpm", "ddim")
# Cosine-schedule offset and beta cap of Nichol & Dhariwal (2021).
_COSINE_S = 0.008
_MAX_BETA = 0.999


def cosine_alpha_bar(steps: int) -> torch.Tensor:
    """ᾱ_t for t = 1..T of the cosine schedule (float64)."""
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + _COSINE_S) / (1 + _COSINE_S) * math.pi / 2) ** 2
    ab = f / f[0]
    betas = (1 - ab[1:] / ab[:-1]).clamp(max=_MAX_BETA)
    return torch.cumprod(1 - betas, dim=0)


class Diffusion(nn.Module):
    """Forward noising and the two samplers.

    Args:
        steps: T, the number of training diffusion steps.
        clip: x0 predictions are clamped to ``[-clip, clip]`` during sampling (normalized
            trajectories live in [-1, 1]; a margin keeps extreme-but-valid plans).
    """

    alpha_bar: torch.Tensor

    def __init__(self, steps: int = 100, clip: float = 1.5) -> None:
        super().__init__()
        self.steps = steps
        self.clip = clip
        self.register_buffer("alpha_bar", cosine_alpha_bar(steps).float(), persistent=False)

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε, with t in [0, T) indexing ᾱ."""
        ab = self.alpha_bar[t].view(-1, *([1] * (x0.dim() - 1)))
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def sample_t(
        self, batch: int, device: torch.device, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Training steps, uniform over [0, T) (drawn for the global batch of a
        data-parallel step, :mod:`drift.distributed`, unless ``generator`` is given)."""
        if generator is None:
            from drift import distributed as D

            return D.randint(self.steps, batch, device=device)
        return torch.randint(0, self.steps, (batch,), device=device, generator=generator)

    def timesteps(self, sampler: str, steps: int | None) -> list[int]:
        """Descending step indices visited by ``sampler`` (all T for DDPM)."""
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler '{sampler}'; use one of {', '.join(SAMPLERS)}")
        if sampler == "ddpm" or steps is None or steps >= self.steps:
            return list(range(self.steps - 1, -1, -1))
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        # evenly spaced, always including the noisiest step T-1 and the final step 0
        idx = torch.linspace(self.steps - 1, 0, steps).round().long().tolist()
        return list(dict.fromkeys(int(i) for i in idx))

    @torch.no_grad()
    def sample(
        self,
        fn: X0Fn,
        shape: tuple[int, ...],
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> torch.Tensor:
        """Draw x0 of ``shape`` (normalized). Seeded by ``generator``: same seed, same plan.

        DDPM uses the posterior q(x_{t-1} | x_t, x0_hat) at every one of the T steps; DDIM
        (η = 0) jumps deterministically between the visited steps.
        """
        ts = self.timesteps(sampler, steps)
        x = torch.randn(shape, generator=generator, device=device)
        ab = self.alpha_bar.to(device)
        b = shape[0]
        for i, t in enumerate(ts):
            tt = torch.full((b,), t, dtype=torch.long, device=device)
            x0 = fn(x, tt).clamp(-self.clip, self.clip)
            if i == len(ts) - 1:
                return x0
            t_prev = ts[i + 1]
            ab_t, ab_p = ab[t], ab[t_prev]
            if sampler == "ddim":
                eps = (x - ab_t.sqrt() * x0) / (1 - ab_t).sqrt()
                x = ab_p.sqrt() * x0 + (1 - ab_p).sqrt() * eps
            else:
                beta = 1 - ab_t / ab_p
                mean = (ab_p.sqrt() * beta / (1 - ab_t)) * x0 + (
                    (1 - beta).sqrt() * (1 - ab_p) / (1 - ab_t)
                ) * x
                var = beta * (1 - ab_p) / (1 - ab_t)
                noise = torch.randn(shape, generator=generator, device=device)
                x = mean + var.sqrt() * noise
        return x
