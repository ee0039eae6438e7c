"""CVAE, the conditional-VAE baseline (Sohn et al. 2015, the paper's "CAVE").

``CVAEPlanner.sample``: ``points: B,N,3 · vel_hist: B,10,2 · goal: B,2 → B,16,2`` metres.

The condition is the baseline's shared scene + goal code (``c_env ⊕ goal``). Training
encodes the ground-truth plan with that condition into a Gaussian posterior q(z | τ, c),
decodes a reparameterized sample, and adds β·KL(q ‖ N(0, I)) to the reconstruction. At
test time z is drawn from the prior with the caller's generator, so a seed fixes the plan.
Every waypoint is decoded independently by one MLP head: nothing ties successive
waypoints together, which is the kinematic incoherence the paper reports for this family.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from drift import distributed as D
from drift import losses as L
from drift.data import Normalizer
from drift.models.base import HORIZON
from drift.models.bc import BaselineConfig, BaselinePlanner, mlp, typed_config

if TYPE_CHECKING:
    from drift.models.base import Batch


@dataclass
class CVAEConfig(BaselineConfig):
    """The CVAE's config: the shared fields plus the VAE's.

    Attributes:
        latent_dim: size of z.
        hidden: width of the posterior and decoder MLPs.
        layers: hidden layers of each MLP.
        kl_weight: β of the KL term (a ``"kl"`` entry in the training weights overrides it,
            e.g. for a warm-up).
    """

    latent_dim: int = 16
    hidden: int = 256
    layers: int = 2
    kl_weight: float = 0.01


class CVAEPlanner(BaselinePlanner):
    """Posterior MLP q(z | τ, c), decoder MLP p(τ | z, c), prior N(0, I)."""

    name = "cvae"
    sampling = "latent"
    cfg: CVAEConfig

    def __init__(self, cfg: CVAEConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__(cfg, normalizer)
        cond = self.encoder.env_dim + cfg.goal_dim
        self.posterior = mlp(HORIZON * 2 + cond, cfg.hidden, 2 * cfg.latent_dim, cfg.layers)
        self.decoder = mlp(cfg.latent_dim + cond, cfg.hidden, HORIZON * 2, cfg.layers)

    @classmethod
    def from_config(cls, config: dict[str, Any], stats: dict[str, Any]) -> CVAEPlanner:
        """Build from ``config()`` output (or a params dict) and the dataset stats."""
        return cls(typed_config(CVAEConfig, config), Normalizer.from_stats(stats))

    def condition(self, batch: Batch) -> torch.Tensor:
        """c = c_env ⊕ goal code: (B, env_dim + goal_dim)."""
        return torch.cat([self.encode(batch).c_env, self.goal_code(batch)], dim=-1)

    def decode(self, z: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """The decoder's output (B, 16, 2), normalized: the plan minus :meth:`anchor`."""
        out: torch.Tensor = self.decoder(torch.cat([z, cond], dim=-1)).view(-1, HORIZON, 2)
        return out

    def loss(
        self, batch: Batch, weights: dict[str, float] | None = None
    ) -> dict[str, torch.Tensor]:
        """Reconstruction MSE + β·KL (+ DRIFT's auxiliaries on the reconstruction)."""
        batch, _ = self.frame_in(batch)
        x0 = self.normalizer.traj_to_norm(batch["traj"])
        cond = self.condition(batch)
        base = self.anchor(batch)
        # the posterior sees what the decoder must produce: the plan's deviation from base
        post_in = torch.cat([(x0 - base).flatten(1), cond], dim=-1)
        mu, logvar = self.posterior(post_in).chunk(2, dim=-1)
        # a bounded log-variance keeps exp() finite early in training
        logvar = logvar.clamp(-10.0, 10.0)
        z = mu + D.randn_like(mu) * (0.5 * logvar).exp()
        recon = self.decode(z, cond) + base
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(-1).mean()
        beta = (weights or {}).get("kl", self.cfg.kl_weight)
        return self.total(L.l_simple(recon, x0), recon, batch, weights, {"kl": (kl, beta)})

    @torch.no_grad()
    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Decode z ~ N(0, I) drawn with ``generator``: (B, 16, 2) metres.

        ``sampler``/``steps`` are unused (one decoder pass).
        """
        batch, rot = self.frame_in(batch)
        cond = self.condition(batch)
        z = torch.randn(
            (cond.shape[0], self.cfg.latent_dim), generator=generator, device=cond.device
        )
        plan = self.normalizer.traj_to_metres(self.decode(z, cond) + self.anchor(batch))
        return self.frame_out(plan, rot)


__all__ = ["CVAEConfig", "CVAEPlanner"]
