"""Collision refinement (drift.refine) and its rows: the straight line and DRIFT refined."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np
import torch

from drift import metrics as M
from drift.evaluate import EvalConfig, evaluate
from drift.metrics import MetricsConfig
from drift.refine import RefineConfig, distance_fields, refine

if TYPE_CHECKING:
    from pathlib import Path


def _line(goal: tuple[float, float]) -> torch.Tensor:
    s = torch.arange(1, 17, dtype=torch.float32) / 16
    return (s.view(16, 1) * torch.tensor(goal)).unsqueeze(0)


def _wall(x: float, half_len: float, y0: float = 0.0) -> torch.Tensor:
    """Points of a wall across the x axis at ``x``, from y0 - half_len to y0 + half_len."""
    y = torch.arange(-half_len, half_len + 1e-6, 0.1) + y0
    return torch.stack([torch.full_like(y, x), y, torch.full_like(y, 0.5)], dim=1)


def _score(plan: torch.Tensor, obst: torch.Tensor) -> bool:
    return bool(M.collisions(plan.numpy(), [obst.numpy()], 0.3, 0.05)[0])


def test_the_distance_field_reads_the_distance_to_the_nearest_point() -> None:
    pts = torch.tensor([[[2.0, 3.0, 0.5]]])
    field = distance_fields(pts, torch.ones(1, 1, dtype=torch.bool), reach_m=5.0, cell_m=0.1)
    n = field.shape[-1]
    # cell (row y, column x) centre at -5 + (i + 0.5) * 0.1
    iy, ix = int((3.0 + 5.0) / 0.1), int((-1.0 + 5.0) / 0.1)
    centre = torch.tensor([-5 + (ix + 0.5) * 0.1, -5 + (iy + 0.5) * 0.1])
    expected = float(torch.linalg.norm(centre - torch.tensor([2.05, 3.05])))
    assert n == 100
    assert abs(float(field[0, 0, iy, ix]) - expected) < 1e-5


def test_a_plan_through_a_wall_is_bent_round_it_with_both_ends_kept() -> None:
    goal = (12.0, 0.0)
    plan = _line(goal)
    wall = _wall(6.0, 1.5)  # 3 m across the line
    mask = torch.ones(1, len(wall), dtype=torch.bool)
    assert _score(plan, wall)
    out = refine(plan, wall.unsqueeze(0), mask, RefineConfig())
    assert not _score(out, wall)
    torch.testing.assert_close(out[0, -1], plan[0, -1])  # the goal end stays
    assert float(out[0, 0].norm()) < 1.5  # it still leaves from the robot
    # smooth: no waypoint step longer than twice the typical one
    full = torch.cat([torch.zeros(1, 2), out[0]])
    seg = (full[1:] - full[:-1]).norm(dim=1)
    assert float(seg.max()) < 2.0 * float(seg.median())


def test_the_wall_side_that_is_open_wins() -> None:
    plan = _line((12.0, 0.0))
    wall = _wall(6.0, 3.0, y0=1.0)  # from y = -2 to y = 4: the short way is to the right
    out = refine(
        plan, wall.unsqueeze(0), torch.ones(1, len(wall), dtype=torch.bool), RefineConfig()
    )
    assert not _score(out, wall)
    assert float(out[0, :, 1].min()) < -2.0 and float(out[0, :, 1].max()) < 0.5


def test_a_clear_plan_and_disabled_refinement_leave_the_plan_alone() -> None:
    plan = _line((10.0, 0.0))
    far = _wall(6.0, 1.0, y0=8.0)  # 7 m beside the line
    mask = torch.ones(1, len(far), dtype=torch.bool)
    torch.testing.assert_close(refine(plan, far.unsqueeze(0), mask, RefineConfig()), plan)
    wall = _wall(6.0, 1.5).unsqueeze(0)
    off = RefineConfig(scale=0.0)
    torch.testing.assert_close(
        refine(plan, wall, torch.ones(1, wall.shape[1], dtype=torch.bool), off), plan
    )
    none = torch.zeros(1, wall.shape[1], dtype=torch.bool)  # padded rows only
    torch.testing.assert_close(refine(plan, wall, none, RefineConfig()), plan)


def test_eval_scores_the_straight_line_and_its_refinement(
    tmp_path: Path, tiny_dataset: Path
) -> None:
    mcfg = MetricsConfig()
    cfg = EvalConfig(latency_runs=1, plot_samples=2, spread_samples=4, device="cpu")
    runs = tmp_path / "runs"
    line = evaluate(
        "line", tiny_dataset, "test", runs / "line" / "eval_test" / "metrics.json", cfg, mcfg
    )  # type: ignore[arg-type]
    assert line["model"] == "line" and "variant" not in line
    # the straight line's PCR is its own line-hit rate, and it hits every line-hit sample
    assert line["PCR"] == line["line_PCR"] and line["PCR_line_hits"] == 100.0
    assert line["FDE"] < 1e-5 and line["plan_spread_m"] == 0.0
    assert line["encoder_visibility"] is None  # no encoder, so no nodes to see with
    cfg.refine = True
    out = runs / "line_refined" / "eval_test" / "metrics.json"
    ref = evaluate("line", tiny_dataset, "test", out, cfg, mcfg)  # type: ignore[arg-type]
    assert ref["variant"] == "refined" and ref["refinement"]["scale"] == cfg.refinement.scale
    # the fabricated posts on the line are passed: most line hits no longer collide
    assert ref["line_hit_samples"] > 0 and ref["PCR_line_hits"] <= 50.0
    assert ref["FDE"] < 1e-5  # the goal end is kept
    from drift.report import collect_runs, render_markdown

    results = collect_runs(runs)
    assert ("line_refined", "test") in {(r.method.slug, r.split) for r in results}
    assert "Straight line + collision refinement" in render_markdown(results)
    json.dumps(ref)


def test_refined_drift_keeps_the_checkpoints_sampler(tmp_path: Path, tiny_dataset: Path) -> None:
    from drift.train import TrainConfig, train

    run = tmp_path / "runs" / "drift"
    train(
        tiny_dataset,
        run,
        "drift",
        None,
        TrainConfig(max_steps=2, epochs=1, batch_size=8, val_every=2, val_samples=8),
    )
    cfg = EvalConfig(latency_runs=1, plot_samples=2, spread_samples=4, device="cpu", refine=True)
    m = evaluate(
        run,
        tiny_dataset,
        "test",
        tmp_path / "runs" / "drift_refined" / "eval_test" / "metrics.json",
        cfg,
        MetricsConfig(),
    )
    assert m["model"] == "drift" and m["variant"] == "refined" and m["sampler"] == "ddim"
    assert m["encoder_visibility"] is not None  # the wrapped planner's nodes
    assert np.isfinite(m["FDE"])
