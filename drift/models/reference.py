"""Reference planners for evaluation: the straight line, and any planner refined.

Neither is trained and neither is in the paper. ``drift eval line SHARDS`` scores the
straight line origin → goal (what a planner that follows the goal alone produces), and
``drift eval RUN SHARDS --refine`` scores RUN's plans after :func:`drift.refine.refine`.
``drift eval line SHARDS --refine`` is the straight line refined the same way: the
reference that tells what a learned planner adds to a local optimizer.
"""

from __future__ import annotations

from typing import Any

import torch

from drift.models.base import HORIZON, Batch, Planner
from drift.refine import RefineConfig, refine

#: the ``drift eval`` checkpoint argument that means the straight line
LINE = "line"


class StraightLine(Planner):
    """16 waypoints evenly spaced on the segment origin → goal."""

    name = LINE
    sampling = "none"

    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        goal = batch["goal"]
        s = torch.arange(1, HORIZON + 1, device=goal.device, dtype=goal.dtype) / HORIZON
        return s.view(1, HORIZON, 1) * goal.unsqueeze(1)

    def config(self) -> dict[str, Any]:
        return {}


class Refined(Planner):
    """``base``'s plans after collision refinement against the batch's own obstacles."""

    def __init__(self, base: Planner, cfg: RefineConfig) -> None:
        super().__init__()
        self.base = base
        self.cfg = cfg
        self.name = base.name
        self.sampling = base.sampling

    @property
    def diffusion(self) -> Any:
        """The base planner's diffusion (the results table names its sampler)."""
        return getattr(self.base, "diffusion", None)

    @property
    def encode(self) -> Any:
        """The base planner's encoder call (the eval's node diagnostics), or None."""
        return getattr(self.base, "encode", None)

    @property
    def goal_frame(self) -> bool:
        """The base planner's frame, so that :meth:`frame_in` feeds :attr:`encode` the
        batch the base planner encodes."""
        return self.base.goal_frame

    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        plan = self.base.sample(batch, sampler=sampler, steps=steps, generator=generator)
        return refine(plan, batch["obstacles"], batch["obstacles_mask"], self.cfg)

    def config(self) -> dict[str, Any]:
        return self.base.config()
