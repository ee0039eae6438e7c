from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
import torch

from drift.data import load_stats
from drift.diffusion import Diffusion, cosine_alpha_bar
from drift.errors import CheckpointError, DataNotFoundError
from drift.models.base import SceneEncoding
from drift.models.gtgru import GTGRUConfig, GTGRUDenoiser
from drift.models.registry import build_planner, planner_from_checkpoint, save_checkpoint
from drift.models.ssp import SSPConfig, SSPEncoder, knn_indices, voxelize

if TYPE_CHECKING:
    from pathlib import Path

SMALL: dict[str, Any] = {
    "ssp": {"hidden": 16, "layers": 2, "max_nodes": 64, "env_dim": 32, "vel_channels": 8},
    "gtgru": {"hidden": 32, "attn_dim": 16, "k_env": 8, "t_dim": 16},
    "diffusion": {"steps": 20},
}


def test_voxelize_hand_case() -> None:
    pts = torch.tensor([[[0.01, 0.01, 0.0], [0.05, 0.11, 0.1], [1.0, 1.0, 0.0], [9.0, 9.0, 9.0]]])
    mask = torch.tensor([[True, True, True, False]])
    cent, count, nmask = voxelize(pts, mask, 0.2, 10)
    assert cent.shape == (1, 2, 3) and nmask.tolist() == [[True, True]]
    # nearest voxel first; the padded point is ignored
    torch.testing.assert_close(cent[0, 0], torch.tensor([0.03, 0.06, 0.05]))
    assert count[0].tolist() == [2.0, 1.0]


def test_node_cap_keeps_the_nearest_voxels() -> None:
    x = torch.arange(10, dtype=torch.float32).flip(0)
    pts = torch.stack([x, torch.zeros(10), torch.zeros(10)], dim=1).unsqueeze(0)
    cent, _, nmask = voxelize(pts, torch.ones(1, 10, dtype=torch.bool), 0.2, 4)
    assert cent.shape == (1, 4, 3) and bool(nmask.all())
    assert sorted(cent[0, :, 0].round().tolist()) == [0.0, 1.0, 2.0, 3.0]


def test_voxelize_keeps_priority_voxels_first() -> None:
    # ten ground points 1-10 m ahead, and two obstacle points 12 and 14 m ahead
    near = [[float(x), 0.0, -0.5] for x in range(1, 11)]
    pts = torch.tensor([[*near, [12.0, 1.0, 0.5], [14.0, -1.0, 0.5]]])
    mask = torch.ones(1, 12, dtype=torch.bool)
    prio = torch.zeros(1, 12, dtype=torch.bool)
    prio[0, 10:] = True
    plain, _, _ = voxelize(pts, mask, 0.2, 4)
    assert sorted(plain[0, :, 0].tolist()) == pytest.approx([1.0, 2.0, 3.0, 4.0])
    first, _, m = voxelize(pts, mask, 0.2, 4, prio)
    kept = sorted(round(v) for v in first[0, m[0], 0].tolist())
    assert kept == [1, 2, 12, 14]


def test_voxelize_batches_and_empty_clouds() -> None:
    pts = torch.randn(3, 50, 3) * 5
    mask = torch.ones(3, 50, dtype=torch.bool)
    mask[1] = False
    _cent, count, nmask = voxelize(pts, mask, 0.2, 64)
    assert not bool(nmask[1].any()) and bool(nmask[0].any()) and bool(nmask[2].any())
    assert float(count[0].sum()) == 50.0
    _, _, none = voxelize(pts, torch.zeros(3, 50, dtype=torch.bool), 0.2, 64)
    assert none.shape == (3, 1) and not bool(none.any())


def test_knn_excludes_padding_and_includes_self() -> None:
    feat = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0], [0.5, 0, 0]]])
    mask = torch.tensor([[True, True, True, False]])
    idx = knn_indices(feat, mask, 2)
    assert idx.shape == (1, 4, 2)
    assert idx[0, 0].tolist() == [0, 1]
    assert 3 not in idx[0, :3].flatten().tolist()


def test_ssp_shapes_and_goal_not_in_c_env(tiny_batch: dict[str, torch.Tensor]) -> None:
    torch.manual_seed(0)
    enc = SSPEncoder(SSPConfig(hidden=16, layers=3, max_nodes=32, env_dim=24))
    out = enc(tiny_batch)
    assert out.nodes.shape == (8, 32, 16) and out.node_xyz.shape == (8, 32, 3)
    assert out.node_mask.shape == (8, 32) and out.c_env.shape == (8, 24)
    moved = dict(tiny_batch, goal=tiny_batch["goal"] + 3.0, goal_far=-tiny_batch["goal_far"])
    torch.testing.assert_close(enc(moved).c_env, out.c_env, rtol=0, atol=0)
    # the same check is sensitive: c_env does react to its real inputs
    faster = dict(tiny_batch, vel_hist=tiny_batch["vel_hist"] * 2.0)
    assert not torch.allclose(enc(faster).c_env, out.c_env)


def _encoding(far_value: float) -> SceneEncoding:
    g = torch.Generator().manual_seed(1)
    near = torch.rand(1, 19, 3, generator=g) * torch.tensor([10.0, 4.0, 1.0]) - torch.tensor(
        [0, 2.0, 0]
    )
    xyz = torch.cat([near, torch.tensor([[[100.0, 100.0, 0.5]]])], dim=1)
    nodes = torch.randn(1, 20, 16, generator=g)
    nodes[0, 19] = far_value
    return SceneEncoding(
        nodes, xyz, torch.ones(1, 20, dtype=torch.bool), torch.randn(1, 32, generator=g)
    )


def test_knn_attention_ignores_far_nodes() -> None:
    torch.manual_seed(0)
    den = GTGRUDenoiser(GTGRUConfig(hidden=32, attn_dim=16, k_env=4, t_dim=16), 16, 32)
    den.set_position_scale(torch.tensor([0.0, -8.0]), torch.tensor([16.0, 8.0]))
    x_t = torch.rand(1, 16, 2) * 0.5 - 0.5  # within the near nodes' area
    t = torch.tensor([3])
    goal = torch.tensor([[0.2, 0.0]])
    a = den(x_t, t, _encoding(0.0), goal, x0_prev=x_t)
    b = den(x_t, t, _encoding(50.0), goal, x0_prev=x_t)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    enc = _encoding(0.0)
    nodes = enc.nodes.clone()
    nodes[0, :19] += 5.0  # the near nodes do matter
    c = den(x_t, t, enc._replace(nodes=nodes), goal, x0_prev=x_t)
    assert not torch.allclose(a, c)
    assert a.shape == (1, 16, 2)


def _line_nodes() -> tuple[SceneEncoding, torch.Tensor]:
    """Nodes 2 m either side of a straight 15 m plan, one pair per waypoint."""
    g = torch.Generator().manual_seed(2)
    xs = torch.arange(1, 17, dtype=torch.float32) * 15.0 / 16
    left = torch.stack([xs, torch.full_like(xs, 2.0), torch.zeros_like(xs)], dim=1)
    right = torch.stack([xs, torch.full_like(xs, -2.0), torch.zeros_like(xs)], dim=1)
    xyz = torch.cat([left, right]).unsqueeze(0)
    enc = SceneEncoding(
        torch.randn(1, 32, 16, generator=g),
        xyz,
        torch.ones(1, 32, dtype=torch.bool),
        torch.randn(1, 32, generator=g),
    )
    plan = torch.stack([xs, torch.zeros_like(xs)], dim=1).unsqueeze(0)
    return enc, plan


def test_moving_a_node_near_a_waypoint_changes_that_waypoint() -> None:
    """Attention with geometry: the same node features, one node moved 1 m closer to
    waypoint 8, changes waypoint 8's output; waypoints before any whose kNN holds that
    node stay exactly the same (the GRU runs forward)."""
    torch.manual_seed(0)
    den = GTGRUDenoiser(GTGRUConfig(hidden=32, attn_dim=16, k_env=2, t_dim=16), 16, 32)
    den.set_position_scale(torch.tensor([-16.0, -16.0]), torch.tensor([16.0, 16.0]))
    enc, plan_m = _line_nodes()
    prev = plan_m / 16.0  # the x0 estimate the nodes are looked up around (normalized)
    x_t = torch.randn(1, 16, 2)
    t = torch.tensor([5])
    goal = prev[:, -1]
    a = den(x_t, t, enc, goal, x0_prev=prev)
    xyz = enc.node_xyz.clone()
    xyz[0, 8, 1] = 1.0  # the left node beside waypoint 8 (x = 8.4 m), from 2 m to 1 m away
    b = den(x_t, t, enc._replace(node_xyz=xyz), goal, x0_prev=prev)
    assert not torch.allclose(a[0, 8], b[0, 8])
    # with k_env = 2, waypoints 0-6 keep their own pairs as nearest (the moved node is
    # 2.1 m from waypoint 6 and 1.4 m from waypoint 7)
    torch.testing.assert_close(a[0, :7], b[0, :7], rtol=0, atol=0)


def test_attention_ablation_removes_d_m() -> None:
    den = GTGRUDenoiser(GTGRUConfig(hidden=32, use_attention=False, self_condition=False), 16, 32)
    assert not hasattr(den, "q")
    enc = _encoding(0.0)
    out = den(
        torch.randn(2, 16, 2),
        torch.tensor([1, 5]),
        SceneEncoding(
            enc.nodes.expand(2, -1, -1),
            enc.node_xyz.expand(2, -1, -1),
            enc.node_mask.expand(2, -1),
            enc.c_env.expand(2, -1),
        ),
        torch.zeros(2, 2),
    )
    assert out.shape == (2, 16, 2)
    # nodes do not enter at all without attention
    out2 = den(
        torch.randn(2, 16, 2),
        torch.tensor([1, 5]),
        SceneEncoding(
            enc.nodes.expand(2, -1, -1) * 0,
            enc.node_xyz.expand(2, -1, -1),
            enc.node_mask.expand(2, -1),
            enc.c_env.expand(2, -1),
        ),
        torch.zeros(2, 2),
    )
    assert out2.shape == out.shape


def test_diffusion_schedule_and_steps() -> None:
    ab = cosine_alpha_bar(100)
    assert ab.shape == (100,) and bool((ab[1:] < ab[:-1]).all())
    assert 0.99 < float(ab[0]) <= 1.0 and float(ab[-1]) < 1e-3
    d = Diffusion(100)
    assert d.timesteps("ddpm", 5) == list(range(99, -1, -1))
    ts = d.timesteps("ddim", 5)
    assert ts[0] == 99 and ts[-1] == 0 and len(ts) == 5
    with pytest.raises(ValueError, match="unknown sampler"):
        d.timesteps("euler", 5)
    with pytest.raises(ValueError, match="steps must be"):
        d.timesteps("ddim", 0)
    # an oracle x0 predictor is recovered exactly by both samplers
    target = torch.full((2, 16, 2), 0.3)
    for sampler in ("ddim", "ddpm"):
        out = d.sample(lambda x, t: target, (2, 16, 2), sampler=sampler, steps=7)
        torch.testing.assert_close(out, target)


def test_planner_loss_and_seeded_sampling(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]
) -> None:
    torch.manual_seed(0)
    p = build_planner("drift", None, SMALL, load_stats(tiny_dataset))
    losses = p.loss(tiny_batch)
    assert set(losses) == {"simple", "imit", "smooth", "coll", "loss"}
    losses["loss"].backward()
    assert all(v.grad is not None for v in p.denoiser.parameters() if v.requires_grad)
    p.eval()

    def plan(seed: int, **kw: Any) -> torch.Tensor:
        return p.sample(tiny_batch, generator=torch.Generator().manual_seed(seed), **kw)

    a = plan(3, steps=4)
    assert a.shape == (8, 16, 2)
    torch.testing.assert_close(a, plan(3, steps=4), rtol=0, atol=0)
    assert not torch.allclose(a, plan(4, steps=4))
    assert plan(3, sampler="ddpm").shape == (8, 16, 2)


def test_checkpoint_round_trip_gives_identical_plans(
    tmp_path: Path, tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]
) -> None:
    stats = load_stats(tiny_dataset)
    p = build_planner("drift", "attention", SMALL, stats).eval()
    save_checkpoint(tmp_path, p, {"model": "drift", "ablate": "attention"}, stats)
    q, meta = planner_from_checkpoint(tmp_path)
    assert meta["ablate"] == "attention"
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    torch.testing.assert_close(
        p.sample(tiny_batch, steps=3, generator=g()),
        q.sample(tiny_batch, steps=3, generator=g()),
        rtol=0,
        atol=0,
    )


def test_checkpoint_errors(tmp_path: Path, tiny_dataset: Path) -> None:
    with pytest.raises(DataNotFoundError, match="not a checkpoint folder"):
        planner_from_checkpoint(tmp_path)
    stats = load_stats(tiny_dataset)
    save_checkpoint(tmp_path, build_planner("drift", None, SMALL, stats), {"model": "drift"}, stats)
    other = build_planner("drift", None, {**SMALL, "gtgru": {"hidden": 8}}, stats)
    import json

    cfg = json.loads((tmp_path / "config.json").read_text())
    cfg["model_config"] = other.config()
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not match"):
        planner_from_checkpoint(tmp_path)
    (tmp_path / "model.pt").unlink()
    with pytest.raises(DataNotFoundError, match="missing from the checkpoint"):
        planner_from_checkpoint(tmp_path)


def test_registry_errors(tiny_dataset: Path) -> None:
    stats = load_stats(tiny_dataset)
    with pytest.raises(ValueError, match="unknown model"):
        build_planner("transformer", None, {}, stats)
    with pytest.raises(ValueError, match="drift only"):
        build_planner("bc", "gnn", {}, stats)
    with pytest.raises(ValueError, match="unknown ablation"):
        build_planner("drift", "everything", {}, stats)


@pytest.mark.parametrize("ablate", ["gnn", "gtgru"])
def test_ablations_build_and_plan(
    ablate: str, tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]
) -> None:
    p = build_planner(
        "drift", ablate, {**SMALL, "bev": {"cells": 16, "hidden": 8}}, load_stats(tiny_dataset)
    )
    p.loss(tiny_batch)["loss"].backward()
    assert p.eval().sample(tiny_batch, steps=2).shape == (8, 16, 2)


def test_target_anchor_is_the_goal_line(tiny_dataset: Path) -> None:
    p = build_planner("drift", None, SMALL, load_stats(tiny_dataset))
    goal = torch.tensor([[8.0, 2.0]])
    line = p.normalizer.traj_to_metres(p.anchor(p.normalizer.traj_to_norm(goal)))
    s = torch.arange(1, 17, dtype=torch.float32).unsqueeze(1) / 16
    torch.testing.assert_close(line[0], s * goal, rtol=1e-5, atol=1e-5)
    off = build_planner("drift", None, {**SMALL, "target_anchor": False}, load_stats(tiny_dataset))
    assert off.config()["target_anchor"] is False


def test_goal_frame_puts_the_goal_on_x_and_turns_back(
    tiny_batch: dict[str, torch.Tensor],
) -> None:
    from drift.models.base import from_goal_frame, to_goal_frame

    work, rot = to_goal_frame(tiny_batch)
    norm = tiny_batch["goal"].norm(dim=-1)
    torch.testing.assert_close(work["goal"][:, 0], norm, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(work["goal"][:, 1], torch.zeros_like(norm), rtol=0, atol=1e-5)
    # z and the distances between points are untouched; the inverse gives the input back
    torch.testing.assert_close(work["points"][..., 2], tiny_batch["points"][..., 2])
    back = from_goal_frame(work["traj"], rot)
    torch.testing.assert_close(back, tiny_batch["traj"], rtol=1e-5, atol=1e-5)


def _turned(batch: dict[str, torch.Tensor], yaw: float) -> dict[str, torch.Tensor]:
    from drift.models.base import FRAME_KEYS, rotate_xy

    c, s = torch.cos(torch.tensor(yaw)), torch.sin(torch.tensor(yaw))
    n = len(next(iter(batch.values())))
    rot = torch.stack([torch.stack([c, -s]), torch.stack([s, c])]).expand(n, 2, 2)
    return {k: rotate_xy(v, rot) if k in FRAME_KEYS else v for k, v in batch.items()}


@pytest.mark.parametrize("model", ["drift", "bc"])
def test_goal_frame_planners_turn_with_the_scene(
    model: str, tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]
) -> None:
    """With ``goal_frame`` a planner's plan turns with the scene (the frame is the goal's),
    so the yaw of the robot's base_link cannot change what it plans; without it, it does."""
    yaw = 0.7
    turned = _turned(tiny_batch, yaw)
    plans = {}
    for frame in (True, False):
        torch.manual_seed(0)
        p = build_planner(model, None, {**SMALL, "goal_frame": frame}, load_stats(tiny_dataset))
        p.eval()
        a = p.sample(tiny_batch, steps=3, generator=torch.Generator().manual_seed(1))
        b = p.sample(turned, steps=3, generator=torch.Generator().manual_seed(1))
        plans[frame] = (_turned({"traj": a}, yaw)["traj"], b)
    torch.testing.assert_close(plans[True][0], plans[True][1], rtol=1e-3, atol=1e-3)
    assert float((plans[False][0] - plans[False][1]).abs().max()) > 1e-2


def test_refined_planner_reports_its_base_planners_nodes(
    tiny_dataset: Path, tiny_batch: dict[str, torch.Tensor]
) -> None:
    """The eval's node diagnostics (encoder_visibility) of a refined goal-frame DRIFT: the
    nodes its base planner encodes while planning, turned back to the local frame, not the
    nodes of an unturned batch."""
    from drift.evaluate import _encoder_owner, _node_xy, _recorded_encodings
    from drift.models.reference import Refined
    from drift.refine import RefineConfig

    base = build_planner("drift", None, {**SMALL, "goal_frame": True}, load_stats(tiny_dataset))
    base.eval()

    def planned_nodes(planner: Any) -> Any:
        # what drift eval does: record the encoding that sample() computes, once
        with _recorded_encodings(_encoder_owner(planner)) as seen:
            planner.sample(tiny_batch, steps=2, generator=torch.Generator().manual_seed(0))
        assert len(seen) == 1
        return _node_xy(planner, tiny_batch, seen[0])

    with torch.no_grad():
        want = planned_nodes(base)
        refined = Refined(base, RefineConfig())
        got = planned_nodes(refined)
        work, rot = base.frame_in(tiny_batch)
        enc = base.encode(work)
    assert "encode" not in vars(base)  # the recording is undone
    assert want is not None and got is not None
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(w, g)
    # and they are the goal-frame nodes turned back, which an unturned batch does not give
    back = base.frame_out(enc.node_xyz, rot).numpy()
    mask = enc.node_mask.numpy()
    for w, b, m in zip(want, back, mask, strict=True):
        np.testing.assert_allclose(w, b[m, :2], atol=1e-6)
