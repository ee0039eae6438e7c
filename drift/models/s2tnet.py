"""S2TNet, the spatio-temporal transformer baseline (Chen et al. 2021).

``S2TNetPlanner.sample``: ``points: B,N,3 · vel_hist: B,10,2 · goal: B,2 → B,16,2`` metres.

The sequence is a goal token followed by 16 learned waypoint queries. Each decoder layer
runs temporal self-attention over that sequence and spatial cross-attention over the scene
tokens: SSP's node embeddings (with their positions), the c_env token and the goal token.
The queries are decoded to 16×2 in one deterministic pass: the transformer attends to the
scene, but nothing recurrent or iterative refines the plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from drift.data import Normalizer
from drift.models.base import HORIZON
from drift.models.bc import BaselineConfig, RegressionPlanner, mlp, typed_config

if TYPE_CHECKING:
    from drift.models.base import Batch


@dataclass
class S2TNetConfig(BaselineConfig):
    """S2TNet's config: the shared fields plus the transformer's.

    Attributes:
        d_model: token width.
        heads: attention heads.
        layers: decoder layers (each: self-attention, cross-attention, feed-forward).
        ff: feed-forward width.
        pos_scale_m: node positions are divided by this before their embedding.
    """

    d_model: int = 64
    heads: int = 4
    layers: int = 2
    ff: int = 128
    pos_scale_m: float = 15.0


class S2TNetPlanner(RegressionPlanner):
    """Goal token + 16 waypoint queries → transformer decoder over scene tokens → 16×2."""

    name = "s2tnet"
    cfg: S2TNetConfig

    def __init__(self, cfg: S2TNetConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__(cfg, normalizer)
        d = cfg.d_model
        self.node_proj = nn.Linear(self.encoder.out_dim, d)
        self.node_pos = nn.Linear(3, d)
        self.env_proj = nn.Linear(self.encoder.env_dim, d)
        self.goal_proj = nn.Linear(cfg.goal_dim, d)
        self.queries = nn.Parameter(torch.randn(HORIZON, d) * 0.02)
        layer = nn.TransformerDecoderLayer(
            d, cfg.heads, cfg.ff, dropout=0.0, activation="gelu", batch_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, cfg.layers)
        self.head = mlp(d, d, 2, layers=1)

    @classmethod
    def from_config(cls, config: dict[str, Any], stats: dict[str, Any]) -> S2TNetPlanner:
        """Build from ``config()`` output (or a params dict) and the dataset stats."""
        return cls(
            typed_config(S2TNetConfig, config),
            Normalizer.from_stats(stats),
        )

    def forward(self, batch: Batch) -> torch.Tensor:
        """The plan in normalized units: (B, 16, 2)."""
        enc = self.encode(batch)
        b = enc.nodes.shape[0]
        goal = self.goal_proj(self.goal_code(batch)).unsqueeze(1)  # B,1,d
        env = self.env_proj(enc.c_env).unsqueeze(1)
        nodes = self.node_proj(enc.nodes) + self.node_pos(enc.node_xyz / self.cfg.pos_scale_m)
        memory = torch.cat([env, goal, nodes], dim=1)
        always = torch.zeros(b, 2, dtype=torch.bool, device=nodes.device)
        pad = torch.cat([always, ~enc.node_mask], dim=1)  # True = ignore
        tgt = torch.cat([goal, self.queries.unsqueeze(0).expand(b, -1, -1)], dim=1)
        h = self.decoder(tgt, memory, memory_key_padding_mask=pad)
        out: torch.Tensor = self.head(h[:, 1:]) + self.anchor(batch)
        return out


__all__ = ["S2TNetConfig", "S2TNetPlanner"]
