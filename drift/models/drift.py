"""DRIFT: SSP scene graph + GTGRU recurrent denoiser + x0-diffusion (paper §IV).

``DriftPlanner.sample``: ``points: B,N,3 · vel_hist: B,10,2 · goal: B,2 → B,16,2`` metres.

Ablations (``ablate``):

- ``None``: the full model;
- ``"attention"``: GTGRU without d_m;
- ``"gnn"``: the encoder is ``drift.models.bev.BEVEncoder`` (BEV cells as nodes);
- ``"gtgru"``: the denoiser is ``drift.models.unet1d.UNet1DDenoiser``.

The two ablation modules live in their own files and are imported only when asked for.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from drift import distributed as D
from drift import losses as L
from drift.data import Normalizer
from drift.diffusion import Diffusion
from drift.models.base import HORIZON, Planner
from drift.models.gtgru import GTGRUConfig, GTGRUDenoiser
from drift.models.ssp import SSPConfig, SSPEncoder

if TYPE_CHECKING:
    from drift.models.base import Batch, Denoiser, SceneEncoder, SceneEncoding

ABLATIONS = ("gnn", "gtgru", "attention")


@dataclass
class DiffusionConfig:
    """Attributes:
    steps: T, training diffusion steps (DDPM samples with all of them).
    clip: clamp of x0 predictions while sampling (normalized units).
    """

    steps: int = 100
    clip: float = 1.5


@dataclass
class DriftConfig:
    """Everything that builds a :class:`DriftPlanner` (stored in ``config.json``)."""

    ssp: SSPConfig = field(default_factory=SSPConfig)
    gtgru: GTGRUConfig = field(default_factory=GTGRUConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    loss: L.LossWeights = field(default_factory=L.LossWeights)
    bev: dict[str, Any] = field(default_factory=dict)
    unet: dict[str, Any] = field(default_factory=dict)
    ablate: str | None = None
    #: the denoiser's output is added to the straight line origin → goal, so it predicts
    #: the deviation from that line (False: the paper's plain MLP_out(h_m)); it wraps any
    #: denoiser, so the ablations keep it and isolate only what they remove
    target_anchor: bool = False
    #: plan in the goal frame: the batch is turned about the robot so that the goal lies
    #: on +x, and the plan is turned back (``drift.models.base``); False: the local frame
    goal_frame: bool = False


def _sub(cls: type[Any], values: dict[str, Any] | None) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in (values or {}).items() if k in names})


def drift_config(config: dict[str, Any]) -> DriftConfig:
    """A typed :class:`DriftConfig` from a JSON/YAML dict (unknown keys ignored)."""
    return DriftConfig(
        ssp=_sub(SSPConfig, config.get("ssp")),
        gtgru=_sub(GTGRUConfig, config.get("gtgru")),
        diffusion=_sub(DiffusionConfig, config.get("diffusion")),
        loss=_sub(L.LossWeights, config.get("loss")),
        bev=dict(config.get("bev") or {}),
        unet=dict(config.get("unet") or {}),
        ablate=config.get("ablate"),
        target_anchor=bool(config.get("target_anchor", False)),
        goal_frame=bool(config.get("goal_frame", False)),
    )


def _call_with(cls: Any, cfg: Any, **extra: Any) -> Any:
    """Instantiate ``cls(cfg, **extra)`` passing only the keyword arguments it accepts."""
    params = inspect.signature(cls).parameters
    kwargs = {k: v for k, v in extra.items() if k in params}
    return cls(cfg, **kwargs)


def _ablation_module(module: str, cls_name: str, cfg_name: str, values: dict[str, Any]) -> Any:
    mod = importlib.import_module(module)
    cls = getattr(mod, cls_name)
    cfg_cls = getattr(mod, cfg_name, None)
    cfg = _sub(cfg_cls, values) if cfg_cls is not None else None
    return cls, cfg


class DriftPlanner(Planner):
    """Encoder + denoiser + diffusion + normalizer, with the paper's losses.

    Args:
        cfg: the model configuration (including ``ablate``).
        normalizer: the dataset's normalizer (its buffers are saved with the weights).
    """

    name = "drift"

    def __init__(self, cfg: DriftConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        if cfg.ablate is not None and cfg.ablate not in ABLATIONS:
            raise ValueError(f"unknown ablation '{cfg.ablate}'; use one of {', '.join(ABLATIONS)}")
        self.cfg = cfg
        self.normalizer = normalizer or Normalizer()
        self.encoder: SceneEncoder
        if cfg.ablate == "gnn":
            cls, sub = _ablation_module("drift.models.bev", "BEVEncoder", "BEVConfig", cfg.bev)
            self.encoder = cls(sub)
        else:
            self.encoder = SSPEncoder(cfg.ssp)
        self.denoiser: Denoiser
        if cfg.ablate == "gtgru":
            cls, sub = _ablation_module(
                "drift.models.unet1d", "UNet1DDenoiser", "UNet1DConfig", cfg.unet
            )
            self.denoiser = _call_with(
                cls, sub, node_dim=self.encoder.out_dim, env_dim=self.encoder.env_dim
            )
        else:
            gcfg = dataclasses.replace(cfg.gtgru, use_attention=cfg.ablate != "attention")
            self.denoiser = GTGRUDenoiser(gcfg, self.encoder.out_dim, self.encoder.env_dim)
        setter = getattr(self.denoiser, "set_position_scale", None)
        if callable(setter):
            with torch.no_grad():
                setter(self.normalizer.traj_lo, self.normalizer.traj_hi)
        self.diffusion = Diffusion(cfg.diffusion.steps, cfg.diffusion.clip)

    @classmethod
    def from_config(cls, config: dict[str, Any], stats: dict[str, Any]) -> DriftPlanner:
        """Build from ``config()`` output (or a params dict) and the dataset stats."""
        return cls(drift_config(config), Normalizer.from_stats(stats))

    def config(self) -> dict[str, Any]:
        return asdict(self.cfg)

    def encode(self, batch: Batch) -> SceneEncoding:
        """Run the scene encoder on a metres batch (velocity normalized here)."""
        inp = dict(batch)
        inp["vel_hist"] = self.normalizer.vel_to_norm(batch["vel_hist"])
        enc: SceneEncoding = self.encoder(inp)
        return enc

    def anchor(self, c_target: torch.Tensor) -> torch.Tensor:
        """The straight line origin → goal in normalized units: (B, 16, 2).

        Normalization is affine per channel, so the line stays straight; it starts at the
        normalized origin (not at 0).
        """
        origin = self.normalizer.traj_to_norm(torch.zeros_like(c_target[:1]))
        s = torch.arange(1, HORIZON + 1, device=c_target.device, dtype=c_target.dtype) / HORIZON
        return origin.unsqueeze(1) + s.view(1, HORIZON, 1) * (c_target - origin).unsqueeze(1)

    @property
    def self_conditioned(self) -> bool:
        return bool(getattr(self.denoiser, "self_conditioned", False))

    def predict_x0(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        enc: SceneEncoding,
        c_target: torch.Tensor,
        x0_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The denoiser's x0 (normalized), on the goal line when ``target_anchor`` is set.

        A self-conditioned denoiser also gets ``x0_prev`` (default: the straight line).
        """
        if self.self_conditioned:
            prev = self.anchor(c_target) if x0_prev is None else x0_prev
            x0: torch.Tensor = self.denoiser(x_t, t, enc, c_target, x0_prev=prev)
        else:
            x0 = self.denoiser(x_t, t, enc, c_target)
        if self.cfg.target_anchor:
            x0 = x0 + self.anchor(c_target)
        return x0

    def loss(
        self, batch: Batch, weights: dict[str, float] | None = None
    ) -> dict[str, torch.Tensor]:
        """L_simple + λ_imit L_imit + λ_smooth L_smooth + λ_coll L_coll (§IV-D)."""
        batch, _ = self.frame_in(batch)
        w = weights or self.cfg.loss.stage(1)
        lw = self.cfg.loss
        norm = self.normalizer
        x0 = norm.traj_to_norm(batch["traj"])
        c_target = norm.traj_to_norm(batch["goal"])
        enc = self.encode(batch)
        b = x0.shape[0]
        t = self.diffusion.sample_t(b, x0.device)
        x_t = self.diffusion.q_sample(x0, t, D.randn_like(x0))
        prev = None
        if self.self_conditioned:
            # half the rows see the straight line as their estimate, half a first pass's
            # own (detached) prediction, as at sampling time after the first step
            line = self.anchor(c_target)
            with torch.no_grad():
                first = self.predict_x0(x_t, t, enc, c_target, line).clamp(
                    -self.diffusion.clip, self.diffusion.clip
                )
            use = D.rand(b, 1, 1, device=x0.device) < 0.5
            prev = torch.where(use, first, line)
        x0_hat = self.predict_x0(x_t, t, enc, c_target, prev)
        pred = norm.traj_to_metres(x0_hat)
        # the auxiliary losses judge a plan; at high noise x0_hat is a guess, and pulling
        # each guess onto the mean plan teaches the denoiser to ignore x_t
        aux_w = self.diffusion.alpha_bar[t] ** lw.aux_t_power
        obst, omask = batch["obstacles"], batch["obstacles_mask"]
        out = {
            "simple": L.l_simple(x0_hat, x0),
            "imit": L.l_imit(pred, batch["traj"], batch["goal"], lw.dtw_gamma, aux_w),
            "smooth": L.l_smooth(pred, lw.xi, aux_w),
            "coll": L.l_coll(pred, obst, omask, lw.r_safe, lw.coll_step_m, aux_w),
        }
        if lw.jerk > 0:
            out["jerk"] = L.l_jerk(pred, aux_w)
        out["loss"] = sum((w.get(k, 0.0) * v for k, v in out.items()), x0.new_zeros(()))
        return out

    @torch.no_grad()
    def sample(
        self,
        batch: Batch,
        *,
        sampler: str = "ddim",
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Plan (B, 16, 2) in metres. The scene is encoded once for all denoising steps."""
        batch, rot = self.frame_in(batch)
        enc = self.encode(batch)
        c_target = self.normalizer.traj_to_norm(batch["goal"])
        b = c_target.shape[0]

        prev: list[torch.Tensor | None] = [None]

        def fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            # self-conditioning: each step reads the previous step's x0
            x0 = self.predict_x0(x, t, enc, c_target, prev[0])
            prev[0] = x0.clamp(-self.diffusion.clip, self.diffusion.clip)
            return x0

        x0 = self.diffusion.sample(
            fn,
            (b, HORIZON, 2),
            sampler=sampler,
            steps=steps,
            generator=generator,
            device=c_target.device,
        )
        return self.frame_out(self.normalizer.traj_to_metres(x0), rot)
