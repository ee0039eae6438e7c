"""Recurrent Denoising Generator: the Graph-Conditioned Time-Aware GRU (paper §IV-C, Alg. 2).

Shapes: ``x_t: B,16,2 (normalized) · t: B · enc: SceneEncoding · c_target: B,2 (normalized)
→ x0_hat: B,16,2 (normalized)``.

Per diffusion step the cell runs over the 16 waypoints in order. At waypoint m:

- sparse cross-attention: query ``MLP_Q(h_{m-1})``, keys/values ``MLP_K/V(E_node)`` of the
  ``k_env`` nodes nearest (xy) to the waypoint's current position → ``d_m``;
- ``x_in = PointEmbed(x_m) + TargetProj(c_target)``;
- ``c_cond = fuse(c_target, c_env, t_embed)``;
- every gate (z, r, h̃) gets ``W x_in + U h + V d_m + C c_cond``;
- ``ŵ_m⁰ = MLP_out(h_m)``.

Departures from the paper (docs/DECISIONS.md), both switchable:

- ``self_condition``: the denoiser also reads an estimate of x0 (the previous denoising
  step's prediction; at the first step, and for half the training rows, the straight line
  to the goal), embedded beside x_t. The kNN nodes are looked up around that estimate,
  not around the noisy x_t, which for most of the schedule is metres of noise.
- ``geometry``: keys and values carry the node − waypoint offset and distance
  (``G_K, G_V(Δxy, ‖Δxy‖)`` added to ``MLP_K/V(E_node)``), so the attention can tell an
  obstacle on the left from one on the right of the waypoint.

Everything that does not depend on ``h`` (the kNN sets, the K/V projections, the ``W x_in``
and ``C c_cond`` terms of all 16 steps) is computed once, batched, before the recurrence;
the loop itself is only the ``U h``/attention part, which keeps batch-1 CPU latency low.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from drift.models.base import FAR, Denoiser, far_padding
from drift.models.ssp import gather_nodes

if TYPE_CHECKING:
    from drift.models.base import SceneEncoding

_MASKED = -1e9


@dataclass
class GTGRUConfig:
    """Hyper-parameters of the GTGRU denoiser.

    Attributes:
        hidden: GRU state size.
        attn_dim: query/key/value size of the sparse cross-attention.
        k_env: nodes attended per waypoint.
        t_dim: size of the diffusion-time embedding.
        use_attention: False removes d_m (the ``attention`` ablation).
        self_condition: read an x0 estimate and look nodes up around it (module docstring).
        geometry: node − waypoint offsets and distances in the keys and values.
        geo_scale_m: offsets and distances are divided by this.
    """

    hidden: int = 64
    attn_dim: int = 64
    k_env: int = 16
    t_dim: int = 32
    use_attention: bool = True
    self_condition: bool = True
    geometry: bool = True
    geo_scale_m: float = 2.0


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of integer steps: (B,) → (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device) / half)
    args = t.float().unsqueeze(1) * freqs.unsqueeze(0)
    return torch.cat([torch.sin(args), torch.cos(args)], dim=1)


def nearest_nodes(
    query_xy: torch.Tensor, node_xyz: torch.Tensor, node_mask: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The k nodes nearest (xy) to every query: indices (B, M, k) and validity (B, M, k)."""
    with torch.no_grad():
        d = torch.cdist(query_xy, far_padding(node_xyz[..., :2], node_mask))
        kk = min(k, d.shape[2])
        dist, idx = torch.topk(d, kk, dim=2, largest=False)
    return idx, dist < 0.5 * FAR


class GTGRUDenoiser(Denoiser):
    """RDG: the GTGRU cell unrolled over the horizon, predicting x0.

    Args:
        cfg: the denoiser's hyper-parameters.
        node_dim: D of ``enc.nodes``.
        env_dim: size of ``enc.c_env``.
    """

    traj_lo: torch.Tensor
    traj_hi: torch.Tensor

    def __init__(self, cfg: GTGRUConfig, node_dim: int, env_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden
        self.t_mlp = nn.Sequential(nn.Linear(cfg.t_dim, h), nn.GELU(), nn.Linear(h, h))
        self.target_enc = nn.Sequential(nn.Linear(2, h), nn.GELU(), nn.Linear(h, h))
        self.fuse = nn.Sequential(nn.Linear(2 * h + env_dim, h), nn.GELU(), nn.Linear(h, h))
        self.point_embed = nn.Sequential(nn.Linear(2, h), nn.GELU(), nn.Linear(h, h))
        self.target_proj = nn.Linear(2, h)
        self.self_conditioned = cfg.self_condition
        if cfg.self_condition:
            self.prev_embed = nn.Sequential(nn.Linear(2, h), nn.GELU(), nn.Linear(h, h))
        self.h0 = nn.Linear(h, h)
        # W (input) and C (condition) of the three gates, stacked: z, r, h̃
        self.w_x = nn.Linear(h, 3 * h)
        self.c_c = nn.Linear(h, 3 * h, bias=False)
        self.u_zr = nn.Linear(h, 2 * h, bias=False)
        self.u_h = nn.Linear(h, h, bias=False)
        if cfg.use_attention:
            self.q = nn.Linear(h, cfg.attn_dim)
            self.k = nn.Linear(node_dim, cfg.attn_dim)
            self.v = nn.Linear(node_dim, cfg.attn_dim)
            self.v_d = nn.Linear(cfg.attn_dim, 3 * h, bias=False)
            if cfg.geometry:
                self.g_k = nn.Sequential(nn.Linear(3, cfg.attn_dim), nn.GELU())
                self.g_v = nn.Sequential(nn.Linear(3, cfg.attn_dim), nn.GELU())
                self.g_k_out = nn.Linear(cfg.attn_dim, cfg.attn_dim, bias=False)
                self.g_v_out = nn.Linear(cfg.attn_dim, cfg.attn_dim, bias=False)
        self.out = nn.Sequential(nn.Linear(h, h), nn.GELU(), nn.Linear(h, 2))
        # position normalizer (metres ↔ normalized) for the kNN query; set by the planner
        self.register_buffer("traj_lo", torch.full((2,), -1.0))
        self.register_buffer("traj_hi", torch.full((2,), 1.0))

    def set_position_scale(self, lo: torch.Tensor, hi: torch.Tensor) -> None:
        """Tell the denoiser how normalized waypoints map to metres (for the kNN)."""
        self.traj_lo.copy_(lo)
        self.traj_hi.copy_(hi)

    def condition(
        self, t: torch.Tensor, enc: SceneEncoding, c_target: torch.Tensor
    ) -> torch.Tensor:
        """c_cond = fuse(c_target, c_env, t_embed): (B, hidden)."""
        t_emb = self.t_mlp(timestep_embedding(t, self.cfg.t_dim))
        cond: torch.Tensor = self.fuse(
            torch.cat([self.target_enc(c_target), enc.c_env, t_emb], dim=-1)
        )
        return cond

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        enc: SceneEncoding,
        c_target: torch.Tensor,
        x0_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x0 (B, M, 2, normalized); ``x0_prev`` is the x0 estimate (self-conditioning)."""
        _b, m, _ = x_t.shape
        hsz = self.cfg.hidden
        cond = self.condition(t, enc, c_target)
        x_in = self.point_embed(x_t) + self.target_proj(c_target).unsqueeze(1)
        where = x_t
        if self.cfg.self_condition:
            if x0_prev is None:
                raise ValueError("a self-conditioned GTGRU needs x0_prev")
            x_in = x_in + self.prev_embed(x0_prev)
            where = x0_prev
        pre = self.w_x(x_in) + self.c_c(cond).unsqueeze(1)  # B, M, 3H
        if self.cfg.use_attention:
            xy = (where + 1.0) * 0.5 * (self.traj_hi - self.traj_lo) + self.traj_lo
            idx, valid = nearest_nodes(xy, enc.node_xyz, enc.node_mask, self.cfg.k_env)
            keys = gather_nodes(self.k(enc.nodes), idx)  # B, M, k, A
            vals = gather_nodes(self.v(enc.nodes), idx)
            if self.cfg.geometry:
                node_xy = gather_nodes(enc.node_xyz[..., :2], idx)  # B, M, k, 2
                off = (node_xy - xy.unsqueeze(2)) / self.cfg.geo_scale_m
                geo = torch.cat([off, off.norm(dim=-1, keepdim=True)], dim=-1)
                keys = keys + self.g_k_out(self.g_k(geo))
                vals = vals + self.g_v_out(self.g_v(geo))
            scale = 1.0 / math.sqrt(self.cfg.attn_dim)
            any_valid = valid.any(dim=2, keepdim=True)  # B, M, 1
            # Everything linear in h or d is folded into per-waypoint tensors once, so the
            # loop does one matvec for the scores and one for d: score = K·(W_q h + b_q)
            # = (K W_q) h + K·b_q, and V_d(Σ α v) = Σ α (V_d v) (V_d has no bias).
            k_h = (keys @ self.q.weight) * scale  # B, M, k, H
            # finite fill: an all-masked row must not put NaN into the backward pass
            k_b = (keys @ self.q.bias) * scale + (~valid).to(keys.dtype) * _MASKED  # B, M, k
            v_g = self.v_d(vals) * any_valid.unsqueeze(-1).to(vals.dtype)  # B, M, k, 3H
        h = torch.tanh(self.h0(cond))
        outs = []
        # per-waypoint views made once: indexing [:, i] inside the loop made the backward
        # pass zero-fill a whole (B, M, ...) gradient for every waypoint
        pres = pre.unbind(1)
        if self.cfg.use_attention:
            k_hs, k_bs, v_gs = k_h.unbind(1), k_b.unbind(1), v_g.unbind(1)
        for i in range(m):
            g = pres[i]
            if self.cfg.use_attention:
                score = (k_hs[i] @ h.unsqueeze(-1)).squeeze(-1) + k_bs[i]  # B, k
                alpha = torch.softmax(score, dim=-1)
                g = g + (alpha.unsqueeze(1) @ v_gs[i]).squeeze(1)  # V_d d_m, B, 3H
            zr = self.u_zr(h)
            z = torch.sigmoid(g[:, :hsz] + zr[:, :hsz])
            r = torch.sigmoid(g[:, hsz : 2 * hsz] + zr[:, hsz:])
            h_tilde = torch.tanh(g[:, 2 * hsz :] + self.u_h(r * h))
            h = (1 - z) * h + z * h_tilde
            outs.append(h)
        x0: torch.Tensor = self.out(torch.stack(outs, dim=1))
        return x0
