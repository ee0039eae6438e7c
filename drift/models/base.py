"""The contract between data, models, training and evaluation.

A batch is a dict of tensors (all in the anchor's local frame, metres):

- ``points``: (B, N, 3) float32, the padded merged LiDAR cloud
- ``points_mask``: (B, N) bool, True where a point is real
- ``points_frame``: (B, N) int64, which scan a point came from (0 = newest)
- ``vel_hist``: (B, 10, 2) float32, (v_x, w_z) at 10 Hz, newest last
- ``goal``: (B, 2) float32, the local goal g_t (= last GT waypoint)
- ``goal_far``: (B, 2) float32, the sampled far goal
- ``traj``: (B, 16, 2) float32, the A* ground truth
- ``obstacles``: (B, K, 3) float32 padded obstacle points (z in the obstacle band)
- ``obstacles_mask``: (B, K) bool

A planner with ``goal_frame`` set works in the goal frame: :meth:`Planner.frame_in` turns
the batch about the robot so that the goal lies on +x, and :meth:`Planner.frame_out`
turns the plan back, so ``loss`` and ``sample`` keep the local frame's contract.

Every model is a ``Planner``: ``loss(batch) -> dict`` of scalar tensors with key
``"loss"`` the total to minimize, and ``sample(batch, ...) -> (B, 16, 2)`` in
metres. The planner owns its normalizer (from the dataset's ``meta/stats.json``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import nn

HORIZON = 16
VEL_FRAMES = 10

Batch = dict[str, torch.Tensor]


#: batch keys holding positions in the local frame (the first two coordinates are xy)
FRAME_KEYS = ("points", "obstacles", "goal", "goal_far", "traj")


# where padding points are put for a nearest-neighbour search (L_coll, the SSP graph, the
# GTGRU's node lookup)
FAR = 1e6


def far_padding(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x`` (B, N, D) with its padding rows (``mask`` False) moved to ``FAR``.

    ``torch.cdist``'s entries depend on their own two rows only, so a search against this
    finds the same real neighbours at the same distances as masking the distance table
    with inf, and the padding at a distance of at least ``FAR`` instead of inf.
    """
    return torch.where(mask.unsqueeze(-1), x, torch.full_like(x, FAR))


def goal_rotation(goal: torch.Tensor) -> torch.Tensor:
    """(B, 2) goals → (B, 2, 2) rotations R with R g on +x (identity for a goal at 0)."""
    th = torch.atan2(goal[:, 1], goal[:, 0])
    c, s = torch.cos(th), torch.sin(th)
    return torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)


def rotate_xy(x: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """``x`` (B, ..., >=2) with its first two coordinates turned by ``rot`` (B, 2, 2)."""
    flat = x.reshape(x.shape[0], -1, x.shape[-1])
    xy = flat[..., :2] @ rot.transpose(1, 2)
    return torch.cat([xy, flat[..., 2:]], dim=-1).reshape(x.shape)


def to_goal_frame(batch: Batch) -> tuple[Batch, torch.Tensor]:
    """The batch turned into the goal frame, and the rotation used (B, 2, 2)."""
    rot = goal_rotation(batch["goal"])
    out = dict(batch)
    for key in FRAME_KEYS:
        if key in batch:
            out[key] = rotate_xy(batch[key], rot)
    return out, rot


def from_goal_frame(x: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """Positions ``x`` (B, ..., >=2) in the goal frame back in the local frame."""
    return rotate_xy(x, rot.transpose(1, 2))


class Planner(nn.Module):
    """Base class of every trainable planner (DRIFT, baselines, ablations)."""

    #: registry name, e.g. "drift", "bc"
    name: str = "planner"
    #: how a non-diffusion planner plans, for the results table: "none" for a
    #: deterministic forward pass, "latent" for one decoder pass from a sampled z
    sampling: str = "none"

    @property
    def goal_frame(self) -> bool:
        """Whether the planner works in the goal frame (its config's ``goal_frame``)."""
        return bool(getattr(getattr(self, "cfg", None), "goal_frame", False))

    def frame_in(self, batch: Batch) -> tuple[Batch, torch.Tensor | None]:
        """The batch in the planner's working frame, and the rotation (None: local)."""
        if not self.goal_frame:
            return batch, None
        return to_goal_frame(batch)

    @staticmethod
    def frame_out(x: torch.Tensor, rot: torch.Tensor | None) -> torch.Tensor:
        """Positions in the working frame back in the local frame."""
        return x if rot is None else from_goal_frame(x, rot)

    def loss(
        self, batch: Batch, weights: dict[str, float] | None = None
    ) -> dict[str, torch.Tensor]:
        """Training losses; key ``"loss"`` is the weighted total."""
        raise NotImplementedError

    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Plan: (B, 16, 2) waypoints in metres, local frame. Deterministic models ignore
        ``sampler``/``steps``; stochastic ones use ``generator`` so a seed fixes the plan."""
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        """JSON-able constructor arguments, stored beside the checkpoint."""
        raise NotImplementedError


class SceneEncoding(NamedTuple):
    """What a scene encoder gives the denoiser.

    - ``nodes``: (B, Nn, D) node features (E_node; BEV cells for the w/o-GNN ablation)
    - ``node_xyz``: (B, Nn, 3) node positions in the local frame, metres (for kNN attention)
    - ``node_mask``: (B, Nn) bool, True for real nodes
    - ``c_env``: (B, D_env) the global environment context (no goal inside)
    """

    nodes: torch.Tensor
    node_xyz: torch.Tensor
    node_mask: torch.Tensor
    c_env: torch.Tensor


class SceneEncoder(nn.Module):
    """Interface: ``forward(batch) -> SceneEncoding`` (SSP, or the BEV-CNN ablation)."""

    out_dim: int
    env_dim: int

    def forward(self, batch: Batch) -> SceneEncoding:  # pragma: no cover - interface
        raise NotImplementedError


class Denoiser(nn.Module):
    """Interface of a diffusion denoiser predicting x0 (GTGRU/RDG, or the 1D U-Net ablation).

    ``forward(x_t: (B, 16, 2) normalized, t: (B,) int64, enc: SceneEncoding,
    c_target: (B, 2) normalized goal) -> x0_hat: (B, 16, 2) normalized``.
    """

    def forward(  # pragma: no cover - interface
        self, x_t: torch.Tensor, t: torch.Tensor, enc: SceneEncoding, c_target: torch.Tensor
    ) -> torch.Tensor:
        raise NotImplementedError
