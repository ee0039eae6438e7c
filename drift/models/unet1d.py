"""The w/o-GTGRU ablation: a 1D temporal U-Net denoiser over the 16 waypoints.

Shapes: ``x_t: B,16,2 (normalized) · t: B · enc.c_env: B,D_env · c_target: B,2
(normalized) → x0_hat: B,16,2 (normalized)``.

The conditioning is DRIFT's: ``c_cond = fuse(TargetProj(c_target), c_env, t_embed)``, and it
modulates every residual block (FiLM: a per-channel scale and shift), so the ablation
swaps only the recurrent, attending denoiser for a convolutional one. It does not read the
scene nodes: a U-Net over time has no per-waypoint query to attend with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from drift.models.base import HORIZON, Denoiser
from drift.models.gtgru import timestep_embedding
from drift.models.ssp import SSPConfig

if TYPE_CHECKING:
    from drift.models.base import SceneEncoding

#: c_env size when the denoiser is built without an encoder (SSP's default).
DEFAULT_ENV_DIM = SSPConfig().env_dim

#: GroupNorm groups (fewer when the channel count is not a multiple).
_GROUPS = 8


@dataclass
class UNet1DConfig:
    """Hyper-parameters of the 1D U-Net.

    Attributes:
        hidden: channels of the first level (doubled at each level down).
        levels: number of down/up levels (16 waypoints halve at most 4 times).
        cond_dim: size of c_cond.
        t_dim: size of the sinusoidal diffusion-step embedding.
        kernel: temporal kernel size of every convolution.
    """

    hidden: int = 16
    levels: int = 2
    cond_dim: int = 64
    t_dim: int = 64
    kernel: int = 3


class FiLMBlock(nn.Module):
    """Conv → GroupNorm → FiLM(c_cond) → GELU → Conv, with a residual connection."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int) -> None:
        super().__init__()
        pad = kernel // 2
        self.conv1 = nn.Conv1d(c_in, c_out, kernel, padding=pad)
        self.norm1 = nn.GroupNorm(math.gcd(_GROUPS, c_out), c_out)
        self.film = nn.Linear(cond_dim, 2 * c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel, padding=pad)
        self.norm2 = nn.GroupNorm(math.gcd(_GROUPS, c_out), c_out)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.norm1(self.conv1(x))
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.act(h * (1 + scale) + shift)
        h = self.act(self.norm2(self.conv2(h)))
        out: torch.Tensor = h + self.skip(x)
        return out


class UNet1DDenoiser(Denoiser):
    """x0-predicting 1D U-Net over the waypoint axis, FiLM-conditioned on c_cond.

    Args:
        cfg: the U-Net's hyper-parameters.
        node_dim: D of ``enc.nodes``; unused (no attention), accepted so DRIFT builds every
            denoiser the same way.
        env_dim: size of ``enc.c_env``.
    """

    def __init__(
        self,
        cfg: UNet1DConfig | None = None,
        node_dim: int | None = None,
        env_dim: int = DEFAULT_ENV_DIM,
    ) -> None:
        super().__init__()
        cfg = cfg or UNet1DConfig()
        if not 1 <= cfg.levels <= 4 or HORIZON % (2**cfg.levels):
            raise ValueError(
                f"UNet1DConfig.levels={cfg.levels}: the {HORIZON} waypoints must halve "
                "evenly at every level (1 to 4)"
            )
        self.cfg = cfg
        self.target_proj = nn.Linear(2, cfg.cond_dim)
        self.t_dim = cfg.t_dim
        self.fuse = nn.Sequential(
            nn.Linear(cfg.cond_dim + env_dim + cfg.t_dim, cfg.cond_dim),
            nn.GELU(),
            nn.Linear(cfg.cond_dim, cfg.cond_dim),
        )
        widths = [cfg.hidden * 2**i for i in range(cfg.levels + 1)]
        self.inp = nn.Conv1d(2, widths[0], cfg.kernel, padding=cfg.kernel // 2)
        self.downs = nn.ModuleList(
            FiLMBlock(widths[i], widths[i + 1], cfg.cond_dim, cfg.kernel) for i in range(cfg.levels)
        )
        self.mid = FiLMBlock(widths[-1], widths[-1], cfg.cond_dim, cfg.kernel)
        self.ups = nn.ModuleList(
            FiLMBlock(widths[i + 1] + widths[i + 1], widths[i], cfg.cond_dim, cfg.kernel)
            for i in reversed(range(cfg.levels))
        )
        self.pool = nn.AvgPool1d(2)
        self.out = nn.Conv1d(widths[0], 2, 1)
        # waypoint index: a U-Net is translation-equivariant in time, but waypoint m sits
        # at a known arc-length fraction of the plan, so tell it where it is
        self.pos = nn.Parameter(torch.zeros(1, widths[0], HORIZON))

    def condition(
        self, t: torch.Tensor, enc: SceneEncoding, c_target: torch.Tensor
    ) -> torch.Tensor:
        """c_cond = fuse(TargetProj(c_target), c_env, t_embed): (B, cond_dim)."""
        tgt = self.target_proj(c_target)
        temb = timestep_embedding(t, self.t_dim)
        cond: torch.Tensor = self.fuse(torch.cat([tgt, enc.c_env, temb], dim=-1))
        return cond

    def forward(
        self, x_t: torch.Tensor, t: torch.Tensor, enc: SceneEncoding, c_target: torch.Tensor
    ) -> torch.Tensor:
        cond = self.condition(t, enc, c_target)
        h = self.inp(x_t.transpose(1, 2)) + self.pos  # B,C,16
        skips: list[torch.Tensor] = []
        for block in self.downs:
            h = block(h, cond)
            skips.append(h)
            h = self.pool(h)
        h = self.mid(h, cond)
        for block in self.ups:
            h = nn.functional.interpolate(h, scale_factor=2.0, mode="nearest")
            h = block(torch.cat([h, skips.pop()], dim=1), cond)
        out: torch.Tensor = self.out(h).transpose(1, 2)
        return out


__all__ = ["UNet1DConfig", "UNet1DDenoiser"]
