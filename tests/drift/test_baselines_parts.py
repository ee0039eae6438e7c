"""The pieces behind the baselines and ablations: BEV raster, U-Net, CVAE, DTG, S2TNet."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pytest
import torch

from drift.data import load_stats
from drift.models.base import HORIZON, SceneEncoding
from drift.models.bc import BCConfig, typed_config
from drift.models.bev import BEVConfig, BEVEncoder, cell_centres, rasterize
from drift.models.registry import build_planner
from drift.models.unet1d import UNet1DConfig, UNet1DDenoiser

if TYPE_CHECKING:
    from pathlib import Path

SMALL: dict[str, Any] = {
    "ssp": {"hidden": 16, "layers": 2, "max_nodes": 64, "env_dim": 32, "vel_channels": 8},
    "goal_dim": 16,
    "hidden": 32,
    "d_model": 32,
    "ff": 64,
    "diffusion": {"steps": 20},
}


@pytest.fixture(autouse=True)
def _one_thread() -> Any:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _planner(tiny_dataset: Path, model: str, **cfg: Any) -> Any:
    torch.manual_seed(0)
    return build_planner(model, None, {**SMALL, **cfg}, load_stats(tiny_dataset)).eval()


def test_rasterize_hand_case() -> None:
    cfg = BEVConfig(range_m=2.0, cells=4)  # 1 m cells, x/y edges at -2, -1, 0, 1, 2
    pts = torch.tensor([[[0.5, -1.5, 0.6], [0.7, -1.2, 0.1], [5.0, 0.0, 1.0], [1.5, 1.5, 0.3]]])
    mask = torch.tensor([[True, True, True, False]])  # the last point is padding
    grid = rasterize(pts, mask, cfg)
    assert grid.shape == (1, 4, 4, 4)
    cell = grid[0, :, 2, 0]  # x in [0, 1) -> row 2, y in [-2, -1) -> column 0
    expected = [
        torch.log1p(torch.tensor(2.0)),
        torch.log1p(torch.tensor(1.0)),
        0.6 / cfg.height_scale_m,
        0.35 / cfg.height_scale_m,
    ]
    torch.testing.assert_close(cell, torch.stack([torch.as_tensor(e) for e in expected]).float())
    # the node layout agrees with the raster: flat index row * cells + column
    torch.testing.assert_close(
        cell_centres(cfg, 0, torch.device("cpu"))[2 * 4 + 0], torch.tensor([0.5, -1.5, 0.0])
    )
    # out-of-range (x = 5 m) and masked points leave every other cell empty
    grid[0, :, 2, 0] = 0
    assert float(grid.abs().sum()) == 0.0


def test_bev_nodes_are_cell_centres_and_goal_free(tiny_batch: dict[str, torch.Tensor]) -> None:
    torch.manual_seed(0)
    cfg = BEVConfig(cells=16, hidden=8, env_dim=32, vel_channels=8)
    enc = BEVEncoder(cfg).eval()
    out = enc(tiny_batch)
    assert out.nodes.shape == (8, 64, 16)
    assert out.node_mask.all()
    torch.testing.assert_close(out.node_xyz[3], cell_centres(cfg, 1, torch.device("cpu")))
    # the 8x8 node grid spans +-16 m in 4 m cells: the first centre is (-14, -14)
    torch.testing.assert_close(out.node_xyz[0, 0], torch.tensor([-14.0, -14.0, 0.0]))
    moved = dict(tiny_batch, goal=tiny_batch["goal"] * -3.0 + 5.0)
    torch.testing.assert_close(enc(moved).c_env, out.c_env, rtol=0, atol=0)
    shifted = dict(tiny_batch, points=tiny_batch["points"] + torch.tensor([4.0, 0.0, 0.0]))
    assert not torch.allclose(enc(shifted).c_env, out.c_env)


def test_bev_and_unet_reject_bad_sizes() -> None:
    with pytest.raises(ValueError, match="cells must be divisible by 4"):
        BEVEncoder(BEVConfig(cells=30))
    with pytest.raises(ValueError, match="must halve evenly"):
        UNet1DDenoiser(UNet1DConfig(levels=5))


def test_unet_conditioning() -> None:
    torch.manual_seed(0)
    net = UNet1DDenoiser(UNet1DConfig(hidden=8, cond_dim=16, t_dim=8), env_dim=12).eval()
    b = 3
    enc = SceneEncoding(
        nodes=torch.randn(b, 5, 4),
        node_xyz=torch.randn(b, 5, 3),
        node_mask=torch.ones(b, 5, dtype=torch.bool),
        c_env=torch.randn(b, 12),
    )
    x = torch.randn(b, HORIZON, 2)
    t = torch.tensor([1, 5, 9])
    goal = torch.randn(b, 2)
    base = net(x, t, enc, goal)
    assert base.shape == (b, HORIZON, 2)
    assert not torch.allclose(net(x, t, enc, goal + 0.5), base)
    assert not torch.allclose(net(x, t + 3, enc, goal), base)
    assert not torch.allclose(net(x, t, enc._replace(c_env=enc.c_env + 1.0), goal), base)
    # a temporal U-Net does not read the node features (that is DRIFT's attention)
    other = enc._replace(nodes=torch.randn_like(enc.nodes))
    torch.testing.assert_close(net(x, t, other, goal), base, rtol=0, atol=0)


def test_typed_config_nested_and_unknown_keys() -> None:
    cfg = typed_config(BCConfig, {"ssp": {"k": 4}, "loss": {"r_safe": 0.4}, "hidden": 8, "x": 1})
    assert cfg.ssp.k == 4
    assert cfg.ssp.hidden == 64  # SSP default kept
    assert cfg.loss.r_safe == 0.4
    assert cfg.hidden == 8


def test_aux_losses_switch(tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]) -> None:
    with_aux = _planner(tiny_dataset, "bc").loss(tiny_batch)
    assert set(with_aux) == {"simple", "imit", "smooth", "coll", "loss"}
    native = _planner(tiny_dataset, "bc", aux_losses=False).loss(tiny_batch)
    assert set(native) == {"simple", "loss"}
    torch.testing.assert_close(native["loss"], native["simple"])


def test_cvae_kl_weight_and_seeded_sampling(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]
) -> None:
    planner = _planner(tiny_dataset, "cvae", kl_weight=0.5, aux_losses=False)
    torch.manual_seed(1)
    out = planner.loss(tiny_batch)
    assert float(out["kl"].detach()) > 0
    torch.testing.assert_close(out["loss"], out["simple"] + 0.5 * out["kl"])
    torch.manual_seed(1)
    off = planner.loss(tiny_batch, {"simple": 1.0, "kl": 0.0})
    torch.testing.assert_close(off["loss"], off["simple"])
    g = [torch.Generator().manual_seed(s) for s in (7, 7, 8)]
    plans = [planner.sample(tiny_batch, generator=gen) for gen in g]
    torch.testing.assert_close(plans[0], plans[1], rtol=0, atol=0)
    assert not torch.allclose(plans[0], plans[2])


def test_dtg_uses_drifts_samplers(tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]) -> None:
    planner = _planner(tiny_dataset, "dtg")
    calls: list[int] = []
    planner.denoiser.register_forward_hook(lambda *_: calls.append(1))
    planner.sample(tiny_batch, sampler="ddim", steps=5, generator=torch.Generator().manual_seed(0))
    assert len(calls) == len(planner.diffusion.timesteps("ddim", 5)) == 5
    calls.clear()
    planner.sample(tiny_batch, sampler="ddpm", generator=torch.Generator().manual_seed(0))
    assert len(calls) == planner.diffusion.steps == 20


def test_dtg_condition_only_in_initial_state(tiny_dataset: Path) -> None:
    planner = _planner(tiny_dataset, "dtg")
    den = planner.denoiser
    x = torch.randn(2, HORIZON, 2)
    ctx = torch.randn(2, planner.cfg.hidden)
    base = den(x, ctx)
    # waypoint m only sees x_1..x_m and h_0: editing x_10 leaves waypoints 1..9 unchanged
    edited = x.clone()
    edited[:, 9] += 1.0
    torch.testing.assert_close(den(edited, ctx)[:, :9], base[:, :9], rtol=0, atol=0)
    assert not torch.allclose(den(x, ctx + 1.0), base)


@pytest.mark.parametrize("model", ["bc", "s2tnet"])
def test_plans_do_not_depend_on_batch_padding(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor], model: str
) -> None:
    planner = _planner(tiny_dataset, model)
    together = planner.sample(tiny_batch)
    n = int(tiny_batch["points_mask"][2].sum())
    alone = {k: v[2:3] for k, v in tiny_batch.items()}
    alone["points"] = alone["points"][:, :n]
    alone["points_mask"] = alone["points_mask"][:, :n]
    alone["points_frame"] = alone["points_frame"][:, :n]
    torch.testing.assert_close(planner.sample(alone), together[2:3], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("anchor", [True, False])
def test_target_anchor_is_the_straight_line(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor], anchor: bool
) -> None:
    planner = _planner(tiny_dataset, "bc", target_anchor=anchor)
    last = planner.head[-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    plan = planner.sample(tiny_batch)
    goal = tiny_batch["goal"]
    if anchor:
        # a zero head leaves the line origin -> goal, evenly spaced
        s = torch.arange(1, HORIZON + 1) / HORIZON
        torch.testing.assert_close(plan, s.view(1, -1, 1) * goal.unsqueeze(1), atol=1e-5, rtol=0)
    else:
        # a zero head gives the normalized origin of the plan box, not the goal
        norm = planner.normalizer
        expected = norm.traj_to_metres(torch.zeros(1, HORIZON, 2)).expand_as(plan)
        torch.testing.assert_close(plan, expected)
        assert float((plan[:, -1] - goal).norm(dim=-1).min()) > 0.5
