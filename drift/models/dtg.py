"""DTG, the diffusion baseline with static conditioning (Liang et al. 2024).

``DTGPlanner.sample``: ``points: B,N,3 · vel_hist: B,10,2 · goal: B,2 → B,16,2`` metres.

One context vector, ``ctx = MLP(c_env ⊕ goal code ⊕ t_embed)`` (scene, velocity and goal
baked in together), initialises the hidden state of a plain GRU that reads the 16 noisy
waypoints and predicts x0. After h_0 the condition never enters again: no attention over
the scene, no per-step gating by the target. That static conditioning is the one thing the
paper says separates DTG from DRIFT, so everything else is DRIFT's: the SSP encoder, the
cosine DDPM schedule trained by x0-prediction, the DDPM/DDIM samplers
(:class:`drift.diffusion.Diffusion`) and the losses.

With ``target_anchor`` (shared with DRIFT, see :mod:`drift.models.bc`) the GRU's output is
added to the straight line origin → goal, exactly as DRIFT's denoiser output is; the
denoiser itself still sees the goal only through h_0.

The GRU is ``torch.nn.GRU``: the same recurrence as unrolling a ``GRUCell`` over the
waypoints, run as one fused call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from drift import distributed as D
from drift import losses as L
from drift.data import Normalizer
from drift.diffusion import Diffusion
from drift.models.base import HORIZON
from drift.models.bc import BaselineConfig, BaselinePlanner, mlp, typed_config
from drift.models.drift import DiffusionConfig
from drift.models.gtgru import timestep_embedding

if TYPE_CHECKING:
    from drift.models.base import Batch


@dataclass
class DTGConfig(BaselineConfig):
    """DTG's config: the shared fields, DRIFT's diffusion settings, the GRU's size.

    Attributes:
        diffusion: T and the sampling clamp (the same defaults as DRIFT).
        hidden: GRU state size (DRIFT's GTGRU default).
        t_dim: size of the diffusion-time embedding.
    """

    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    hidden: int = 64
    t_dim: int = 32


class StaticGRUDenoiser(nn.Module):
    """x0 = MLP_out(GRU(PointEmbed(x_t); h_0 = tanh(W ctx))): the condition enters once."""

    def __init__(self, ctx_dim: int, hidden: int) -> None:
        super().__init__()
        self.h0 = nn.Linear(ctx_dim, hidden)
        self.point_embed = mlp(2, hidden, hidden, layers=1)
        self.gru = nn.GRU(hidden, hidden, batch_first=True)
        self.out = mlp(hidden, hidden, 2, layers=1)

    def forward(self, x_t: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        h0 = torch.tanh(self.h0(ctx)).unsqueeze(0)  # 1, B, H
        seq, _ = self.gru(self.point_embed(x_t), h0)
        out: torch.Tensor = self.out(seq)
        return out


class DTGPlanner(BaselinePlanner):
    """SSP + static context + GRU denoiser + DRIFT's diffusion."""

    name = "dtg"
    cfg: DTGConfig

    def __init__(self, cfg: DTGConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__(cfg, normalizer)
        ctx_in = self.encoder.env_dim + cfg.goal_dim + cfg.t_dim
        self.context = mlp(ctx_in, cfg.hidden, cfg.hidden, layers=1)
        self.denoiser = StaticGRUDenoiser(cfg.hidden, cfg.hidden)
        self.diffusion = Diffusion(cfg.diffusion.steps, cfg.diffusion.clip)

    @classmethod
    def from_config(cls, config: dict[str, Any], stats: dict[str, Any]) -> DTGPlanner:
        """Build from ``config()`` output (or a params dict) and the dataset stats."""
        return cls(typed_config(DTGConfig, config), Normalizer.from_stats(stats))

    def static_context(self, scene_goal: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """ctx = MLP(c_env ⊕ goal ⊕ t_embed): (B, hidden)."""
        temb = timestep_embedding(t, self.cfg.t_dim)
        out: torch.Tensor = self.context(torch.cat([scene_goal, temb], dim=-1))
        return out

    def scene_goal(self, batch: Batch) -> torch.Tensor:
        """c_env ⊕ goal code, computed once per plan: (B, env_dim + goal_dim)."""
        return torch.cat([self.encode(batch).c_env, self.goal_code(batch)], dim=-1)

    def loss(
        self, batch: Batch, weights: dict[str, float] | None = None
    ) -> dict[str, torch.Tensor]:
        """x0 MSE at a uniform t (L_simple) + DRIFT's auxiliaries on x0_hat."""
        batch, _ = self.frame_in(batch)
        x0 = self.normalizer.traj_to_norm(batch["traj"])
        b = x0.shape[0]
        t = self.diffusion.sample_t(b, x0.device)
        x_t = self.diffusion.q_sample(x0, t, D.randn_like(x0))
        ctx = self.static_context(self.scene_goal(batch), t)
        x0_hat = self.denoiser(x_t, ctx) + self.anchor(batch)
        return self.total(L.l_simple(x0_hat, x0), x0_hat, batch, weights)

    @torch.no_grad()
    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Plan (B, 16, 2) in metres with DRIFT's samplers; the scene is encoded once."""
        batch, rot = self.frame_in(batch)
        sg = self.scene_goal(batch)
        base = self.anchor(batch)

        def fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            out: torch.Tensor = self.denoiser(x, self.static_context(sg, t)) + base
            return out

        x0 = self.diffusion.sample(
            fn,
            (sg.shape[0], HORIZON, 2),
            sampler=sampler,
            steps=steps,
            generator=generator,
            device=sg.device,
        )
        return self.frame_out(self.normalizer.traj_to_metres(x0), rot)


__all__ = ["DTGConfig", "DTGPlanner", "StaticGRUDenoiser"]
