"""Structured Scene Perception (SSP): the LiDAR cloud as a latent graph (paper §IV-B, Alg. 1).

Shapes: ``points: B,N,3 · points_mask: B,N · vel_hist: B,10,2 (normalized) →
nodes: B,Nn,D · node_xyz: B,Nn,3 · node_mask: B,Nn · c_env: B,D_env``.

Implementation choice: dense batched torch, not torch_geometric. The graphs are small
(at most ``max_nodes`` nodes per sample, k = 8), so a padded ``(B, Nn, Nn)`` distance
matrix plus ``topk`` builds every kNN graph of the batch in one kernel, and the edge MLP
runs on one ``(B, Nn, k, 2D)`` tensor. torch_geometric is not installed here; its sparse
scatter path would need a flattened ``edge_index`` (``B·Nn·k`` rows) and a
``batch`` vector, which on CPU at these sizes buys nothing over the dense
``topk``/``gather`` and costs an extra dependency. Measured on this 2-core CPU with the
quick preset (B = 1, 256 nodes), the whole encoder runs in about 2 ms.

Node cap: when a cloud has more than ``max_nodes`` occupied voxels, voxels holding an
obstacle point (the batch's ``obstacles``: the sample's points in the obstacle band above
its local ground, the same points PCR and L_coll use) are kept first, nearest to the robot
(xy distance) first, and the remaining slots go to the nearest other voxels. Ranking by
distance alone kept the 128 nearest voxels of the quick preset, which are ground within a
few metres of the robot: the obstacles 3-15 m ahead that a plan must avoid never reached
the encoder, and every planner collided almost exactly where the straight line to the
goal collides (97.8 % of those samples for DRIFT, 0.0 % elsewhere). The choice is
deterministic (no RNG at eval) and costs one sort, whereas farthest-point sampling needs
``max_nodes`` sequential steps, which on batch 1 alone would eat most of the 30 ms
latency budget.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from drift.models.base import FAR, SceneEncoder, SceneEncoding, far_padding

if TYPE_CHECKING:
    from drift.models.base import Batch

# Voxel integer coordinates are offset and packed into one int64 key, 16 bits per axis
# (+-6.5 km at 0.2 m, far beyond the 30 m crop; outliers are clamped to the edge) and the
# batch index above them (up to 2^15 samples per batch).
_KEY_BITS = 16
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
_KEY_MAX = (1 << _KEY_BITS) - 1


def pillar_nodes(
    points: torch.Tensor,
    mask: torch.Tensor,
    hag: torch.Tensor,
    is_obst: torch.Tensor,
    max_nodes: int,
    pillar_m: float,
    ground_pillar_m: float,
    region_m: float,
    ground_share: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nodes that cover the region a plan can reach: obstacle pillars, then ground pillars.

    Obstacle points (``is_obst``) within ``region_m`` (xy) of the robot are pooled into
    ``pillar_m`` columns, the other points into coarser ``ground_pillar_m`` columns; one
    node per occupied column at the centroid of its points. Each sample keeps its obstacle
    columns nearest first, up to ``max_nodes`` minus the ground reserve (``ground_share``
    of the cap, or more when obstacle columns run short), then its ground columns nearest
    first. Obstacle columns are kept before ground ones: the first collision of a path is
    with an obstacle, and ground is where the path may go.

    Returns:
        ``centroid (B, Nn, 3)``, ``count (B, Nn)``, ``max height above ground (B, Nn)``,
        ``obstacle flag (B, Nn)`` float and ``node_mask (B, Nn)`` bool.
    """
    b, n, _ = points.shape
    device, dtype = points.device, points.dtype
    inside = mask & (torch.linalg.vector_norm(points[..., :2], dim=-1) <= region_m)
    if n == 0 or not bool(inside.any()):
        z = points.new_zeros(b, 1)
        return (
            points.new_zeros(b, 1, 3),
            z,
            z,
            z,
            torch.zeros(b, 1, dtype=torch.bool, device=device),
        )
    obst = is_obst & inside
    cell = torch.where(obst, torch.full_like(hag, pillar_m), torch.full_like(hag, ground_pillar_m))
    ij = (torch.floor(points[..., :2] / cell.unsqueeze(-1)).to(torch.int64) + _KEY_OFFSET).clamp(
        0, _KEY_MAX
    )
    bidx = torch.arange(b, device=device).unsqueeze(1).expand(b, n)
    # key: batch | ground flag | i | j, so unique() sorts by sample, obstacles first
    key = (
        (bidx << (2 * _KEY_BITS + 1))
        | ((~obst).to(torch.int64) << (2 * _KEY_BITS))
        | (ij[..., 0] << _KEY_BITS)
        | ij[..., 1]
    )
    uniq, inverse = torch.unique(key[inside], return_inverse=True)
    flat_pts, flat_hag = points[inside], hag[inside]
    nv = uniq.shape[0]
    sums = torch.zeros(nv, 3, dtype=dtype, device=device).index_add_(0, inverse, flat_pts)
    counts = torch.zeros(nv, dtype=dtype, device=device).index_add_(
        0, inverse, torch.ones_like(flat_hag)
    )
    top = torch.full((nv,), float("-inf"), dtype=dtype, device=device).scatter_reduce_(
        0, inverse, flat_hag, reduce="amax", include_self=True
    )
    cent = sums / counts.unsqueeze(1)
    vb = uniq >> (2 * _KEY_BITS + 1)
    ground = ((uniq >> (2 * _KEY_BITS)) & 1).to(torch.bool)
    per_obst = torch.bincount(vb[~ground], minlength=b)
    reserve = round(max_nodes * ground_share)
    obst_cap = torch.clamp(
        torch.full_like(per_obst, max_nodes)
        - torch.minimum(
            torch.bincount(vb[ground], minlength=b), torch.full_like(per_obst, reserve)
        ),
        min=0,
    )
    # within a sample and group, nearest first
    dist = torch.linalg.vector_norm(cent[:, :2], dim=1)
    order = torch.argsort(dist)
    order = order[torch.argsort((vb * 2 + ground.to(torch.int64))[order], stable=True)]
    vb, ground, cent, counts, top = vb[order], ground[order], cent[order], counts[order], top[order]
    group = vb * 2 + ground.to(torch.int64)
    sizes = torch.bincount(group, minlength=2 * b)
    starts = torch.cumsum(sizes, 0) - sizes
    rank = torch.arange(nv, device=device) - starts[group]
    n_obst_kept = torch.minimum(per_obst, obst_cap)
    keep = torch.where(ground, rank < (max_nodes - n_obst_kept[vb]), rank < n_obst_kept[vb])
    slot = torch.where(ground, n_obst_kept[vb] + rank, rank)
    kept_per = torch.bincount(vb[keep], minlength=b)
    nn_ = max(1, int(kept_per.max()))
    out_c = points.new_zeros(b, nn_, 3)
    out_n = points.new_zeros(b, nn_)
    out_h = points.new_zeros(b, nn_)
    out_o = points.new_zeros(b, nn_)
    out_m = torch.zeros(b, nn_, dtype=torch.bool, device=device)
    vk, sk = vb[keep], slot[keep]
    out_c[vk, sk] = cent[keep]
    out_n[vk, sk] = counts[keep]
    out_h[vk, sk] = top[keep]
    out_o[vk, sk] = (~ground[keep]).to(dtype)
    out_m[vk, sk] = True
    return out_c, out_n, out_h, out_o, out_m


@dataclass
class SSPConfig:
    """Hyper-parameters of the SSP encoder.

    Attributes:
        voxel_m: voxel edge of the node grid (paper: 0.2 m).
        max_nodes: node cap per sample (obstacle voxels first, then nearest to the robot).
        obstacle_first: fill the node cap with voxels of obstacle points first (see the
            module docstring); False ranks every voxel by distance alone.
        k: neighbours of the kNN graph (paper: 8).
        hidden: width of every EdgeConv layer.
        layers: number of stacked EdgeConv layers.
        vel_channels: channels of the velocity 1D-CNN.
        env_dim: size of c_env.
        coord_scale_m: node coordinates are divided by this before entering the network.
        density_scale: log1p(points per voxel) is divided by this.
        selection: ``pillars`` (obstacle columns over the planning region, then ground
            columns; :func:`pillar_nodes`) or ``nearest`` (the paper's voxel grid capped
            by distance, obstacle voxels first; :func:`voxelize`).
        pillar_m: obstacle column size (``pillars``).
        ground_pillar_m: ground column size (``pillars``).
        region_m: nodes come from within this xy radius of the robot (``pillars``).
        ground_share: share of the node cap kept for ground columns (``pillars``).
        height_scale_m: heights above ground are divided by this (``pillars``).
    """

    voxel_m: float = 0.2
    max_nodes: int = 256
    k: int = 8
    hidden: int = 64
    layers: int = 3
    vel_channels: int = 32
    env_dim: int = 128
    coord_scale_m: float = 15.0
    density_scale: float = 3.0
    obstacle_first: bool = True
    selection: str = "pillars"
    pillar_m: float = 0.4
    ground_pillar_m: float = 2.0
    region_m: float = 16.0
    ground_share: float = 0.2
    height_scale_m: float = 1.5


def voxelize(
    points: torch.Tensor,
    mask: torch.Tensor,
    voxel_m: float,
    max_nodes: int,
    priority: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batched voxel grid: one node per occupied voxel, centroid and point count.

    Args:
        points: (B, N, 3) metres.
        mask: (B, N) bool, True for real points.
        voxel_m: voxel edge in metres.
        max_nodes: cap on nodes per sample; the nearest to the origin (xy) are kept.
        priority: (B, N) bool; voxels holding a priority point are kept before all
            others (each group nearest first).

    Returns:
        ``centroid (B, Nn, 3)``, ``count (B, Nn)`` float, ``node_mask (B, Nn)`` bool, where
        ``Nn = min(max_nodes, most voxels in any sample)`` (at least 1).
    """
    b, n, _ = points.shape
    device = points.device
    if n == 0 or not bool(mask.any()):
        return (
            points.new_zeros(b, 1, 3),
            points.new_zeros(b, 1),
            torch.zeros(b, 1, dtype=torch.bool, device=device),
        )
    ijk = (torch.floor(points / voxel_m).to(torch.int64) + _KEY_OFFSET).clamp(0, _KEY_MAX)
    key = (ijk[..., 0] << (2 * _KEY_BITS)) | (ijk[..., 1] << _KEY_BITS) | ijk[..., 2]
    # The batch index is the most significant part, so unique() sorts voxels by sample.
    bidx = torch.arange(b, device=device).unsqueeze(1).expand(b, n)
    key = key + (bidx << (3 * _KEY_BITS))
    flat_key = key[mask]
    flat_pts = points[mask]
    uniq, inverse = torch.unique(flat_key, return_inverse=True)
    nv = uniq.shape[0]
    sums = torch.zeros(nv, 3, dtype=points.dtype, device=device)
    sums.index_add_(0, inverse, flat_pts)
    counts = torch.zeros(nv, dtype=points.dtype, device=device)
    counts.index_add_(0, inverse, torch.ones_like(flat_pts[:, 0]))
    cent = sums / counts.unsqueeze(1)
    vb = uniq >> (3 * _KEY_BITS)
    # Order voxels by (sample, priority, xy distance): the first max_nodes of each are kept.
    dist = torch.linalg.vector_norm(cent[:, :2], dim=1)
    if priority is not None:
        hits = torch.zeros(nv, dtype=points.dtype, device=device)
        hits.index_add_(0, inverse, priority[mask].to(points.dtype))
        # a rank offset beyond any distance in the cloud puts priority voxels first
        dist = dist + (hits <= 0).to(points.dtype) * (dist.max() + 1.0)
    dist_rank = torch.argsort(dist)
    order = dist_rank[torch.argsort(vb[dist_rank], stable=True)]
    vb, cent, counts = vb[order], cent[order], counts[order]
    per_sample = torch.bincount(vb, minlength=b)
    starts = torch.cumsum(per_sample, 0) - per_sample
    slot = torch.arange(nv, device=device) - starts[vb]
    nn_ = max(1, min(max_nodes, int(per_sample.max())))
    keep = slot < nn_
    out_c = points.new_zeros(b, nn_, 3)
    out_n = points.new_zeros(b, nn_)
    out_m = torch.zeros(b, nn_, dtype=torch.bool, device=device)
    out_c[vb[keep], slot[keep]] = cent[keep]
    out_n[vb[keep], slot[keep]] = counts[keep]
    out_m[vb[keep], slot[keep]] = True
    return out_c, out_n, out_m


def knn_indices(feat: torch.Tensor, mask: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, Nn, k) of each node's k nearest valid nodes (itself included).

    Where a sample has fewer than k valid nodes, the missing neighbours point at the
    node itself, which leaves the EdgeConv max unchanged (its edge term is zero).
    """
    b, nn_, _ = feat.shape
    # the indices carry no gradient; padding nodes are moved far away as neighbours
    # instead of masking the (B, Nn, Nn) table (the real entries are the same)
    with torch.no_grad():
        d = torch.cdist(feat, far_padding(feat, mask))
        kk = min(k, nn_)
        dist, idx = torch.topk(d, kk, dim=2, largest=False)
    self_idx = torch.arange(nn_, device=feat.device).view(1, nn_, 1).expand(b, nn_, kk)
    idx = torch.where(dist < 0.5 * FAR, idx, self_idx)
    if kk < k:
        idx = torch.cat([idx, self_idx[..., :1].expand(b, nn_, k - kk)], dim=2)
    return idx


def gather_nodes(h: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``h[b, idx[b, ...]]`` for ``h: (B, Nn, D)`` and ``idx: (B, ...)`` → ``(B, ..., D)``."""
    b, nn_, d = h.shape
    offs = (torch.arange(b, device=h.device) * nn_).view(b, *([1] * (idx.dim() - 1)))
    return h.reshape(b * nn_, d)[(idx + offs).reshape(-1)].reshape(*idx.shape, d)


class EdgeConv(nn.Module):
    """h_i ← max_j MLP(h_i ⊕ (h_j − h_i)) over the kNN neighbourhood of i."""

    def __init__(self, d_in: int, d_out: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(2 * d_in, d_out), nn.LayerNorm(d_out), nn.GELU(), nn.Linear(d_out, d_out)
        )

    def forward(self, h: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        hj = gather_nodes(h, idx)  # B, Nn, k, D
        hi = h.unsqueeze(2).expand_as(hj)
        out: torch.Tensor = self.mlp(torch.cat([hi, hj - hi], dim=-1)).amax(dim=2)
        return out


class VelocityCNN(nn.Module):
    """1D-CNN over the (normalized) velocity history: (B, 10, 2) → (B, C)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(2, channels, 3, padding=1),
            nn.GELU(),
            nn.Conv1d(channels, channels, 3, padding=1),
            nn.GELU(),
        )
        self.out_dim = 2 * channels

    def forward(self, vel: torch.Tensor) -> torch.Tensor:
        f = self.net(vel.transpose(1, 2))  # B, C, T
        # newest frame (last) plus a global max: recent motion matters most
        return torch.cat([f[..., -1], f.amax(dim=-1)], dim=-1)


class SSPEncoder(SceneEncoder):
    """Voxel graph + dynamic EdgeConv + velocity CNN → ``SceneEncoding`` (goal excluded).

    Reads ``points``, ``points_mask``, ``obstacles``, ``obstacles_mask`` (metres) and
    ``vel_hist`` (normalized by the planner) from the batch; never reads ``goal``.
    """

    def __init__(self, cfg: SSPConfig) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.selection not in ("pillars", "nearest"):
            raise ValueError(f"SSPConfig.selection must be pillars or nearest, got {cfg.selection}")
        # node features: centroid (3), log density; pillars add height above ground, flag
        dims = [6 if cfg.selection == "pillars" else 4] + [cfg.hidden] * cfg.layers
        self.convs = nn.ModuleList(EdgeConv(a, b) for a, b in itertools.pairwise(dims))
        self.vel = VelocityCNN(cfg.vel_channels)
        self.fuse = nn.Sequential(
            nn.Linear(cfg.hidden + self.vel.out_dim, cfg.env_dim),
            nn.GELU(),
            nn.Linear(cfg.env_dim, cfg.env_dim),
        )
        self.out_dim = cfg.hidden
        self.env_dim = cfg.env_dim

    def nodes(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Node centroids (B, Nn, 3), input features (B, Nn, F) and mask (B, Nn)."""
        cfg = self.cfg
        if cfg.selection == "pillars":
            points, mask = batch["points"], batch["points_mask"]
            hag = batch.get("points_hag")
            is_obst = batch.get("points_obst")
            if hag is None or is_obst is None:
                raise ValueError(
                    "SSP pillars need the batch's points_hag and points_obst "
                    "(drift.data.collate makes them)"
                )
            cent, count, top, flag, nmask = pillar_nodes(
                points,
                mask,
                hag,
                is_obst,
                cfg.max_nodes,
                cfg.pillar_m,
                cfg.ground_pillar_m,
                cfg.region_m,
                cfg.ground_share,
            )
            feat = torch.cat(
                [
                    cent / cfg.coord_scale_m,
                    torch.log1p(count).unsqueeze(-1) / cfg.density_scale,
                    (top / cfg.height_scale_m).unsqueeze(-1),
                    flag.unsqueeze(-1),
                ],
                dim=-1,
            )
            return cent, feat * nmask.unsqueeze(-1), nmask
        points, mask, priority = batch["points"], batch["points_mask"], None
        if cfg.obstacle_first and "obstacles" in batch:
            obst, omask = batch["obstacles"], batch["obstacles_mask"]
            points = torch.cat([obst, points], dim=1)
            mask = torch.cat([omask, mask], dim=1)
            priority = torch.cat([omask, torch.zeros_like(batch["points_mask"])], dim=1)
        cent, count, nmask = voxelize(points, mask, cfg.voxel_m, cfg.max_nodes, priority)
        feat = torch.cat(
            [cent / cfg.coord_scale_m, torch.log1p(count).unsqueeze(-1) / cfg.density_scale],
            dim=-1,
        )
        return cent, feat, nmask

    def forward(self, batch: Batch) -> SceneEncoding:
        cfg = self.cfg
        cent, h, nmask = self.nodes(batch)
        # first layer: graph in coordinate space; later layers: in feature space (dynamic)
        idx = knn_indices(cent, nmask, cfg.k)
        for i, conv in enumerate(self.convs):
            if i > 0:
                idx = knn_indices(h, nmask, cfg.k)
            h = conv(h, idx)
        h = h * nmask.unsqueeze(-1)
        pooled = h.masked_fill(~nmask.unsqueeze(-1), float("-inf")).amax(dim=1)
        c_lidar = torch.where(torch.isfinite(pooled), pooled, torch.zeros_like(pooled))
        c_vel = self.vel(batch["vel_hist"])
        c_env = self.fuse(torch.cat([c_lidar, c_vel], dim=-1))
        return SceneEncoding(nodes=h, node_xyz=cent, node_mask=nmask, c_env=c_env)
