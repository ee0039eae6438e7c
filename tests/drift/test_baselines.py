"""The four baselines and the three DRIFT ablations: shapes, checkpoints, overfitting.

All models are built small (a few thousand to ~100 k weights) through the registry, exactly
as ``drift train --model NAME [--ablate A]`` builds them.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import pytest
import torch

from drift.data import load_stats
from drift.models.base import HORIZON
from drift.models.registry import build_planner, planner_from_checkpoint, save_checkpoint

if TYPE_CHECKING:
    from pathlib import Path

SSP_SMALL = {"hidden": 16, "layers": 2, "max_nodes": 64, "env_dim": 32, "vel_channels": 8}
SMALL: dict[str, Any] = {
    "ssp": SSP_SMALL,
    "goal_dim": 16,
    "hidden": 64,
    "layers": 2,
    "latent_dim": 8,
    "d_model": 32,
    "ff": 64,
    "diffusion": {"steps": 20},
    "gtgru": {"hidden": 32, "attn_dim": 32, "k_env": 8, "t_dim": 16},
    "bev": {"cells": 16, "hidden": 8, "env_dim": 32, "vel_channels": 8},
    "unet": {"hidden": 16, "cond_dim": 32, "t_dim": 16},
}
CASES = [
    ("bc", None),
    ("cvae", None),
    ("s2tnet", None),
    ("dtg", None),
    ("drift", "gnn"),
    ("drift", "gtgru"),
    ("drift", "attention"),
]
IDS = [m if a is None else f"{m}-{a}" for m, a in CASES]
STOCHASTIC = {"cvae", "dtg", "drift"}


@pytest.fixture(autouse=True)
def _one_thread() -> Any:
    # on a shared 2-core box, intra-op threads oversubscribe it: ~50x slower small steps
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _build(tiny_dataset: Path, model: str, ablate: str | None, **cfg: Any) -> Any:
    torch.manual_seed(0)
    return build_planner(model, ablate, {**SMALL, **cfg}, load_stats(tiny_dataset))


def _plan(planner: Any, batch: dict[str, torch.Tensor], seed: int = 3) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    out: torch.Tensor = planner.sample(batch, sampler="ddim", steps=4, generator=gen)
    return out


@pytest.mark.parametrize(("model", "ablate"), CASES, ids=IDS)
def test_shapes_and_gradients(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor], model: str, ablate: str | None
) -> None:
    planner = _build(tiny_dataset, model, ablate)
    losses = planner.loss(tiny_batch)
    assert losses["loss"].shape == ()
    assert torch.isfinite(losses["loss"])
    losses["loss"].backward()
    # the scene encoder learns from the plan loss (the encoder is not a dead branch)
    enc_grads = [p.grad for p in planner.encoder.parameters() if p.grad is not None]
    assert enc_grads
    assert any(float(g.abs().sum()) > 0 for g in enc_grads)
    planner.eval()
    plan = _plan(planner, tiny_batch)
    assert plan.shape == (8, HORIZON, 2)
    assert plan.dtype == torch.float32
    assert torch.isfinite(plan).all()


@pytest.mark.parametrize(("model", "ablate"), CASES, ids=IDS)
def test_checkpoint_round_trip(
    tmp_path: Path,
    tiny_dataset: Path,
    tiny_batch: dict[str, torch.Tensor],
    model: str,
    ablate: str | None,
) -> None:
    planner = _build(tiny_dataset, model, ablate)
    opt = torch.optim.Adam(planner.parameters(), 1e-3)
    planner.loss(tiny_batch)["loss"].backward()
    opt.step()  # weights away from their init, so a lost tensor would show
    planner.eval()
    stats = load_stats(tiny_dataset)
    save_checkpoint(tmp_path / "ckpt", planner, {"model": model, "ablate": ablate}, stats)
    json.loads((tmp_path / "ckpt" / "config.json").read_text())  # plain JSON, no pickles
    loaded, meta = planner_from_checkpoint(tmp_path / "ckpt")
    assert meta["model"] == model
    assert type(loaded) is type(planner)
    assert loaded.config() == planner.config()
    torch.testing.assert_close(
        _plan(loaded, tiny_batch), _plan(planner, tiny_batch), rtol=0, atol=0
    )
    if model in STOCHASTIC:
        assert not torch.equal(_plan(loaded, tiny_batch, seed=4), _plan(loaded, tiny_batch))


# (steps, lr, λ_imit) per model: enough for each to fit one batch of 8 in a few seconds
OVERFIT = {
    "bc": (80, 1e-2, 0.0),
    "cvae": (80, 1e-2, 0.0),
    "s2tnet": (80, 5e-3, 0.0),
    "dtg": (80, 1e-2, 0.0),
}
DRIFT_OVERFIT = (80, 5e-3, 0.0)


@pytest.mark.parametrize(("model", "ablate"), CASES, ids=IDS)
def test_overfits_one_batch(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor], model: str, ablate: str | None
) -> None:
    planner = _build(tiny_dataset, model, ablate)
    steps, lr, imit = OVERFIT.get(model, DRIFT_OVERFIT)
    gt = tiny_batch["traj"]
    planner.eval()
    before = float((_plan(planner, tiny_batch) - gt).norm(dim=-1).mean())
    planner.train()
    opt = torch.optim.Adam(planner.parameters(), lr)
    # the fit, not the curriculum, is under test: no smoothness/collision terms
    weights = {"simple": 1.0, "imit": imit, "smooth": 0.0, "coll": 0.0}
    history = []
    for _ in range(steps):
        loss = planner.loss(tiny_batch, weights)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
    planner.eval()
    after = float((_plan(planner, tiny_batch) - gt).norm(dim=-1).mean())
    first, last = sum(history[:10]) / 10, sum(history[-10:]) / 10
    assert last < 0.3 * first, (first, last)
    # mean waypoint error of the sampled plan, metres
    assert after < 0.5 * before, (before, after)
    assert after < 0.5, after
