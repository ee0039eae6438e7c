"""BC, the behaviour-cloning baseline, and what every baseline shares.

``BCPlanner.sample``: ``points: B,N,3 · vel_hist: B,10,2 · goal: B,2 → B,16,2`` metres.

BC is one deterministic map from the scene to the plan: SSP's ``c_env`` (the max-pooled
graph feature fused with the velocity CNN, exactly DRIFT's encoder) and an encoding of the
goal go through an MLP that regresses all 16 waypoints at once.

Fairness (shared by every baseline through :class:`BaselinePlanner`): the same
:class:`~drift.models.ssp.SSPEncoder`, the same normalizer, and the same training terms as
DRIFT. Each family's native objective takes the ``simple`` slot (x0/waypoint MSE in
normalized units; the ELBO reconstruction for the CVAE) and, with ``aux_losses`` on (the
default), DRIFT's L_imit, L_smooth and L_coll enter with the weights of the same
curriculum. A baseline then differs from DRIFT only in its architecture, which is what the
paper's comparison is about. ``aux_losses: false`` trains the native objective alone.

The output parametrization is DRIFT's too: with ``target_anchor`` (the key DRIFT reads from
the same shared ``train.model`` block, default on) every baseline predicts its plan as a
deviation from the straight line origin → goal. The paper has no such anchor; it is a
choice of this implementation of DRIFT, so the baselines get it as well, and switching
``train.model.target_anchor`` off turns it off for all eight rows at once.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import torch
from torch import nn

from drift import losses as L
from drift.data import Normalizer
from drift.losses import LossWeights
from drift.models.base import HORIZON, Planner
from drift.models.ssp import SSPConfig, SSPEncoder

if TYPE_CHECKING:
    from drift.models.base import Batch, SceneEncoding

C = TypeVar("C")


def typed_config(cls: type[C], config: dict[str, Any] | None) -> C:
    """``cls`` (a config dataclass) from a JSON/YAML dict; unknown keys are ignored.

    Nested dataclass fields (``ssp``, ``loss``) are built recursively; type hints are
    resolved where each field was declared, so subclasses in other modules work too.
    """
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name not in (config or {}):
            continue
        value = (config or {})[f.name]
        ftype = hints.get(f.name)
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype) and isinstance(value, dict):
            value = typed_config(ftype, value)
        kwargs[f.name] = value
    return cls(**kwargs)


def mlp(d_in: int, hidden: int, d_out: int, layers: int = 2) -> nn.Sequential:
    """``layers`` Linear+GELU blocks of width ``hidden`` and a linear head."""
    mods: list[nn.Module] = []
    d = d_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.GELU()]
        d = hidden
    mods.append(nn.Linear(d, d_out))
    return nn.Sequential(*mods)


@dataclass
class BaselineConfig:
    """What every baseline's config holds.

    Attributes:
        ssp: the scene encoder (DRIFT's, same defaults).
        loss: loss weights and the constants of L_imit/L_coll (r_safe, soft-DTW gamma).
        aux_losses: add DRIFT's L_imit/L_smooth/L_coll to the native objective.
        goal_dim: size of the goal encoding.
        target_anchor: predict the deviation from the straight line origin → goal (as
            DRIFT does); False predicts the plan itself.
        goal_frame: plan in the goal frame (as DRIFT does; ``drift.models.base``).
    """

    ssp: SSPConfig = field(default_factory=SSPConfig)
    loss: LossWeights = field(default_factory=LossWeights)
    aux_losses: bool = True
    goal_dim: int = 64
    target_anchor: bool = False
    goal_frame: bool = False


class BaselinePlanner(Planner):
    """SSP encoder + goal encoder + normalizer, and the shared loss assembly.

    Subclasses build their head in ``__init__`` and implement ``loss``/``sample`` with
    :meth:`encode`, :meth:`goal_code` and :meth:`total`.
    """

    cfg: BaselineConfig

    def __init__(self, cfg: BaselineConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.normalizer = normalizer or Normalizer()
        self.encoder = SSPEncoder(cfg.ssp)
        self.goal_enc = mlp(2, cfg.goal_dim, cfg.goal_dim, layers=1)

    def config(self) -> dict[str, Any]:
        return dataclasses.asdict(self.cfg)

    def encode(self, batch: Batch) -> SceneEncoding:
        """The scene encoding of a metres batch (velocity normalized here, goal unused)."""
        inp = dict(batch)
        inp["vel_hist"] = self.normalizer.vel_to_norm(batch["vel_hist"])
        enc: SceneEncoding = self.encoder(inp)
        return enc

    def goal_norm(self, batch: Batch) -> torch.Tensor:
        """The local goal in normalized trajectory units: (B, 2)."""
        return self.normalizer.traj_to_norm(batch["goal"])

    def anchor(self, batch: Batch) -> torch.Tensor:
        """What the head's output is added to: (B, 16, 2), normalized.

        The straight line from the origin to the goal when ``target_anchor`` is on (the
        normalization is affine per channel, so the line stays straight and starts at the
        normalized origin), else zeros.
        """
        goal = self.goal_norm(batch)
        if not self.cfg.target_anchor:
            return goal.new_zeros(goal.shape[0], HORIZON, 2)
        origin = self.normalizer.traj_to_norm(torch.zeros_like(goal[:1]))
        s = torch.arange(1, HORIZON + 1, device=goal.device, dtype=goal.dtype) / HORIZON
        return origin.unsqueeze(1) + s.view(1, HORIZON, 1) * (goal - origin).unsqueeze(1)

    def goal_code(self, batch: Batch) -> torch.Tensor:
        """The goal encoding: (B, goal_dim)."""
        out: torch.Tensor = self.goal_enc(self.goal_norm(batch))
        return out

    def total(
        self,
        simple: torch.Tensor,
        pred_norm: torch.Tensor,
        batch: Batch,
        weights: dict[str, float] | None,
        extra: dict[str, tuple[torch.Tensor, float]] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Assemble the loss dict: the native ``simple`` term, DRIFT's auxiliaries, extras.

        Args:
            simple: the family's native objective (normalized units).
            pred_norm: the predicted plan (B, 16, 2), normalized.
            batch: the batch (metres).
            weights: curriculum weights (keys simple, imit, smooth, coll); None = stage 1.
            extra: further terms ``name: (value, weight)`` (e.g. the CVAE's KL).
        """
        w = weights or self.cfg.loss.stage(1)
        lw = self.cfg.loss
        pred = self.normalizer.traj_to_metres(pred_norm)
        out: dict[str, torch.Tensor] = {"simple": simple}
        total = w.get("simple", 1.0) * simple
        if self.cfg.aux_losses:
            out["imit"] = L.l_imit(pred, batch["traj"], batch["goal"], lw.dtw_gamma)
            out["smooth"] = L.l_smooth(pred, lw.xi)
            out["coll"] = L.l_coll(
                pred, batch["obstacles"], batch["obstacles_mask"], lw.r_safe, lw.coll_step_m
            )
            for key in ("imit", "smooth", "coll"):
                total = total + w.get(key, 0.0) * out[key]
        for key, (value, weight) in (extra or {}).items():
            out[key] = value
            total = total + weight * value
        out["loss"] = total
        return out


class RegressionPlanner(BaselinePlanner):
    """A deterministic regressor: ``forward`` gives the normalized plan, trained by MSE."""

    def loss(
        self, batch: Batch, weights: dict[str, float] | None = None
    ) -> dict[str, torch.Tensor]:
        """Waypoint MSE (normalized) + DRIFT's auxiliaries (see ``drift.models.bc``)."""
        batch, _ = self.frame_in(batch)
        pred = self(batch)
        simple = L.l_simple(pred, self.normalizer.traj_to_norm(batch["traj"]))
        return self.total(simple, pred, batch, weights)

    @torch.no_grad()
    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """The plan (B, 16, 2) in metres; ``sampler``, ``steps``, ``generator`` are unused."""
        batch, rot = self.frame_in(batch)
        return self.frame_out(self.normalizer.traj_to_metres(self(batch)), rot)


@dataclass
class BCConfig(BaselineConfig):
    """BC's config: the shared fields plus the regressor's size.

    Attributes:
        hidden: width of the regression MLP.
        layers: hidden layers of the regression MLP.
    """

    hidden: int = 256
    layers: int = 3


class BCPlanner(RegressionPlanner):
    """Deterministic regression ``MLP(c_env ⊕ goal) → 16×2`` (behaviour cloning)."""

    name = "bc"
    cfg: BCConfig

    def __init__(self, cfg: BCConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__(cfg, normalizer)
        self.head = mlp(self.encoder.env_dim + cfg.goal_dim, cfg.hidden, HORIZON * 2, cfg.layers)

    @classmethod
    def from_config(cls, config: dict[str, Any], stats: dict[str, Any]) -> BCPlanner:
        """Build from ``config()`` output (or a params dict) and the dataset stats."""
        return cls(typed_config(BCConfig, config), Normalizer.from_stats(stats))

    def forward(self, batch: Batch) -> torch.Tensor:
        """The plan in normalized units: (B, 16, 2)."""
        enc = self.encode(batch)
        x = torch.cat([enc.c_env, self.goal_code(batch)], dim=-1)
        out: torch.Tensor = self.head(x).view(-1, HORIZON, 2) + self.anchor(batch)
        return out


__all__ = [
    "BCConfig",
    "BCPlanner",
    "BaselineConfig",
    "BaselinePlanner",
    "RegressionPlanner",
    "mlp",
    "typed_config",
]
