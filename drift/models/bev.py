"""The w/o-GNN ablation: a bird's-eye-view occupancy grid and a small U-Net instead of SSP.

Shapes: ``points: B,N,3 · points_mask: B,N · vel_hist: B,10,2 (normalized) →
nodes: B,G²,D · node_xyz: B,G²,3 · node_mask: B,G² · c_env: B,D_env`` with
``G = cells // 2`` (the U-Net's output is one level below the input grid).

Everything but the scene graph stays as in SSP, so the ablation isolates the relational
bias: the same velocity 1D-CNN, the same ``c_env = MLP(c_lidar ⊕ c_vel)`` with no goal
inside, and nodes with metric positions so DRIFT's kNN cross-attention still retrieves the
cells nearest each waypoint. A cell is a node whether or not it holds points: free space
is information for a planner, and a fixed node set keeps the attention dense and cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from drift.models.base import SceneEncoder, SceneEncoding
from drift.models.ssp import VelocityCNN

if TYPE_CHECKING:
    from drift.models.base import Batch

#: Raster channels: log point count, obstacle-band log count, max height, mean height.
BEV_CHANNELS = 4

#: GroupNorm groups (fewer when the channel count is not a multiple).
_GROUPS = 8


@dataclass
class BEVConfig:
    """Hyper-parameters of the BEV encoder.

    Attributes:
        range_m: the grid spans [-range_m, range_m] in x and y (the shards crop at 30 m;
            the plan reaches 15 m, so the default keeps the part the plan can touch).
        cells: grid cells per side (must be divisible by 4: two U-Net levels).
        hidden: channels of the first U-Net level (doubled at each level down).
        vel_channels: channels of the velocity 1D-CNN (as SSP).
        env_dim: size of c_env (as SSP).
        obstacle_z_min: lower edge of the obstacle height band (local frame, metres).
        obstacle_z_max: upper edge of the obstacle height band.
        height_scale_m: heights are divided by this before entering the network.
    """

    range_m: float = 16.0
    cells: int = 64
    hidden: int = 16
    vel_channels: int = 32
    env_dim: int = 128
    obstacle_z_min: float = 0.2
    obstacle_z_max: float = 1.5
    height_scale_m: float = 2.0


def rasterize(
    points: torch.Tensor,
    mask: torch.Tensor,
    cfg: BEVConfig,
    hag: torch.Tensor | None = None,
    is_obst: torch.Tensor | None = None,
) -> torch.Tensor:
    """Batched BEV raster of a padded cloud: (B, N, 3) → (B, 4, cells, cells).

    Row index = x cell, column index = y cell, both increasing with the coordinate.
    Points outside the grid or masked out are dropped. One scatter per channel, no
    per-point loop. With ``hag`` (height above the cloud's ground) and ``is_obst`` (the
    metrics' obstacle band, :mod:`drift.data`), the band channel and the heights are
    measured above the ground, as PCR counts obstacles; without them, in base_link z.
    """
    b, n, _ = points.shape
    g = cfg.cells
    cell_m = 2 * cfg.range_m / g
    ij = torch.floor((points[..., :2] + cfg.range_m) / cell_m).to(torch.int64)
    inside = mask & (ij >= 0).all(-1) & (ij < g).all(-1)
    bidx = torch.arange(b, device=points.device).unsqueeze(1).expand(b, n)
    flat = (bidx * g * g + ij[..., 0] * g + ij[..., 1])[inside]
    z = (points[..., 2] if hag is None else hag)[inside]
    if is_obst is None:
        band = ((z >= cfg.obstacle_z_min) & (z <= cfg.obstacle_z_max)).to(points.dtype)
    else:
        band = is_obst[inside].to(points.dtype)
    size = b * g * g
    count = points.new_zeros(size).index_add_(0, flat, torch.ones_like(z))
    obst = points.new_zeros(size).index_add_(0, flat, band)
    zsum = points.new_zeros(size).index_add_(0, flat, z)
    zmax = points.new_full((size,), float("-inf")).scatter_reduce_(
        0, flat, z, reduce="amax", include_self=True
    )
    occupied = count > 0
    zmax = torch.where(occupied, zmax, torch.zeros_like(zmax))
    zmean = torch.where(occupied, zsum / count.clamp_min(1), torch.zeros_like(zsum))
    grid = torch.stack(
        [
            torch.log1p(count),
            torch.log1p(obst),
            zmax / cfg.height_scale_m,
            zmean / cfg.height_scale_m,
        ],
        dim=1,
    )
    # (b·g·g, C) in (sample, row, column) order → (B, C, rows, columns)
    return grid.view(b, g, g, BEV_CHANNELS).permute(0, 3, 1, 2).contiguous()


def cell_centres(cfg: BEVConfig, level: int, device: torch.device) -> torch.Tensor:
    """(G², 3) metric centres of the cells at U-Net ``level`` (0 = the input grid), z = 0."""
    g = cfg.cells // (2**level)
    cell_m = 2 * cfg.range_m / g
    c = (torch.arange(g, device=device, dtype=torch.float32) + 0.5) * cell_m - cfg.range_m
    gx, gy = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([gx, gy, torch.zeros_like(gx)], dim=-1).reshape(g * g, 3)


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.GroupNorm(math.gcd(_GROUPS, c_out), c_out),
        nn.GELU(),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.GroupNorm(math.gcd(_GROUPS, c_out), c_out),
        nn.GELU(),
    )


class BEVEncoder(SceneEncoder):
    """BEV raster → 2-level U-Net → cells as nodes; velocity CNN; ``c_env`` (goal excluded).

    Reads ``points``, ``points_mask`` (metres) and ``vel_hist`` (normalized by the
    planner); never reads ``goal``.
    """

    centres: torch.Tensor

    def __init__(self, cfg: BEVConfig | None = None) -> None:
        super().__init__()
        cfg = cfg or BEVConfig()
        if cfg.cells % 4:
            raise ValueError(f"BEVConfig.cells must be divisible by 4, got {cfg.cells}")
        self.cfg = cfg
        h = cfg.hidden
        self.down0 = _block(BEV_CHANNELS, h)
        self.down1 = _block(h, 2 * h)
        self.mid = _block(2 * h, 4 * h)
        self.up = nn.ConvTranspose2d(4 * h, 2 * h, 2, stride=2)
        self.dec = _block(4 * h, 2 * h)
        self.pool = nn.MaxPool2d(2)
        self.vel = VelocityCNN(cfg.vel_channels)
        self.fuse = nn.Sequential(
            nn.Linear(4 * h + self.vel.out_dim, cfg.env_dim),
            nn.GELU(),
            nn.Linear(cfg.env_dim, cfg.env_dim),
        )
        self.out_dim = 2 * h
        self.env_dim = cfg.env_dim
        self.register_buffer("centres", cell_centres(cfg, 1, torch.device("cpu")), persistent=False)

    def forward(self, batch: Batch) -> SceneEncoding:
        grid = rasterize(
            batch["points"],
            batch["points_mask"],
            self.cfg,
            batch.get("points_hag"),
            batch.get("points_obst"),
        )
        f0 = self.down0(grid)  # B,h,G,G
        f1 = self.down1(self.pool(f0))  # B,2h,G/2,G/2
        mid = self.mid(self.pool(f1))  # B,4h,G/4,G/4
        dec = self.dec(torch.cat([self.up(mid), f1], dim=1))  # B,2h,G/2,G/2
        b = grid.shape[0]
        nodes = dec.flatten(2).transpose(1, 2)  # B,(G/2)²,2h, row-major like centres
        node_xyz = self.centres.unsqueeze(0).expand(b, -1, -1)
        node_mask = torch.ones(nodes.shape[:2], dtype=torch.bool, device=nodes.device)
        c_lidar = mid.amax(dim=(2, 3))
        c_vel = self.vel(batch["vel_hist"])
        c_env = self.fuse(torch.cat([c_lidar, c_vel], dim=-1))
        return SceneEncoding(nodes=nodes, node_xyz=node_xyz, node_mask=node_mask, c_env=c_env)


__all__ = ["BEVConfig", "BEVEncoder", "cell_centres", "rasterize"]
