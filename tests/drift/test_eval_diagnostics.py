"""Diagnostics of `drift eval`: does a planner use the scene?

encoder visibility, plan spread, the scene-shuffled variant, the train subset, and the
report's diagnostics table and shuffled row.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np
import pytest

from drift.data import ShardDataset
from drift.evaluate import (
    EvalConfig,
    SceneShuffled,
    encoder_visibility,
    evaluate,
    first_line_hits,
)
from drift.metrics import MetricsConfig

if TYPE_CHECKING:
    from pathlib import Path


def _post(x: float, y: float = 0.0) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    return np.stack([x + 0.1 * np.cos(th), y + 0.1 * np.sin(th), np.full(24, 0.5)], axis=1)


def test_first_line_hit_is_where_the_line_meets_the_obstacle() -> None:
    cfg = MetricsConfig()
    goal = np.array([[10.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    obst = [_post(6.0), np.zeros((0, 3)), _post(6.0)]  # hit, nothing, beside the line
    hits = first_line_hits(goal, obst, cfg, 16)
    assert hits[1] is None and hits[2] is None
    assert hits[0] is not None
    # the first densified point within 0.3 m of a post of radius 0.1 m at x = 6
    assert hits[0][0] == pytest.approx(6.0 - 0.1 - cfg.collision_radius, abs=cfg.densify_m + 1e-6)
    assert abs(hits[0][1]) < 1e-9


def test_encoder_visibility_counts_hits_near_a_node() -> None:
    hits = [np.array([5.0, 0.0]), np.array([8.0, 1.0]), None]
    near = [np.array([[5.2, 0.1], [20.0, 0.0]]), np.array([[0.0, 0.0]]), np.zeros((0, 2))]
    assert encoder_visibility(hits, near, 0.5) == pytest.approx(50.0)
    assert encoder_visibility(hits, None, 0.5) is None
    assert encoder_visibility([None], [np.zeros((0, 2))], 0.5) is None


def test_scene_shuffle_swaps_every_anchor_and_keeps_its_own_obstacles(tiny_dataset: Path) -> None:
    ds = ShardDataset(tiny_dataset, "test")
    sh = SceneShuffled(ds, seed=0)
    assert len(sh) == len(ds)
    assert (sh.donor != np.arange(len(ds))).all()
    for i in range(len(ds)):
        row, own = sh[i], ds[i]
        donor = ds[int(sh.donor[i])]
        # the whole scene moves: the per-point heights and obstacle flags that the pillar
        # nodes read stay aligned with the points (they were the row's own before)
        for key in ("points", "points_frame", "points_hag", "points_obst", "obstacles"):
            assert np.array_equal(row[key], donor[key]), key
        assert len(row["points_hag"]) == len(row["points"])
        assert np.array_equal(row["own_obstacles"], own["obstacles"])
        assert np.array_equal(row["goal"], own["goal"])
        assert not np.array_equal(row["points"], own["points"])


def test_scene_shuffle_never_gives_an_anchor_its_own_cloud() -> None:
    class Fake:
        def __init__(self) -> None:
            self.ids = [f"bag:{a:06d}:{g}" for a in range(5) for g in range(3)]

        def sample_ids(self) -> list[str]:
            return self.ids

        def __len__(self) -> int:
            return len(self.ids)

    fake = Fake()
    sh = SceneShuffled(fake, seed=3)  # type: ignore[arg-type]
    anchor = [sid.rsplit(":", 1)[0] for sid in fake.ids]
    for i, d in enumerate(sh.donor):
        assert anchor[int(d)] != anchor[i]


def _trained(tmp_path: Path, tiny_dataset: Path) -> Path:
    from drift.train import TrainConfig, train

    run = tmp_path / "runs" / "drift"
    cfg = TrainConfig(max_steps=3, epochs=1, batch_size=8, val_every=3, val_samples=8)
    train(tiny_dataset, run, "drift", None, cfg)
    return run


def test_eval_writes_diagnostics_and_the_shuffled_variant(
    tmp_path: Path, tiny_dataset: Path
) -> None:
    run = _trained(tmp_path, tiny_dataset)
    mcfg = MetricsConfig()
    cfg = EvalConfig(latency_runs=1, plot_samples=2, spread_samples=8, device="cpu")
    m = evaluate(run, tiny_dataset, "test", run / "eval_test" / "metrics.json", cfg, mcfg)
    # most fabricated scenes put a post on the straight line
    assert m["line_hit_samples"] > 0
    assert m["encoder_visibility"] is not None and 0.0 <= m["encoder_visibility"] <= 100.0
    # a diffusion planner samples: two seeds give different plans
    assert m["plan_spread_m"] is not None and m["plan_spread_m"] > 0.0
    assert m["spread_samples"] == 8
    assert m["scene_shuffled"] is False and "variant" not in m
    import pyarrow.parquet as pq

    per = pq.read_table(run / "eval_test" / "per_sample.parquet").to_pydict()
    assert sum(per["line_hits"]) == m["line_hit_samples"]

    cfg.shuffle_scenes = True
    out = tmp_path / "runs" / "drift_scene_shuffled" / "eval_test" / "metrics.json"
    s = evaluate(run, tiny_dataset, "test", out, cfg, mcfg)
    assert s["variant"] == "scene_shuffled" and s["scene_shuffled"] is True
    # scored against each sample's own obstacles: the straight line is the same
    assert s["line_PCR"] == m["line_PCR"] and s["line_hit_samples"] == m["line_hit_samples"]

    cfg.shuffle_scenes = False
    cfg.train_max_samples = 10
    t = evaluate(run, tiny_dataset, "train", run / "eval_train" / "metrics.json", cfg, mcfg)
    assert t["n"] == 10

    from drift.report import collect_runs, render_markdown, results_json

    results = collect_runs(tmp_path / "runs")
    slugs = {(r.method.slug, r.split) for r in results}
    assert ("drift_scene_shuffled", "test") in slugs and ("drift", "train") in slugs
    md = render_markdown(results)
    assert "DRIFT, scenes shuffled" in md
    assert "Diagnostics" in md and "encoder visibility" in md
    js = results_json(results)
    assert js["test"]["drift_scene_shuffled"]["variant"] == "scene_shuffled"
    assert js["train"]["drift"]["n"] == 10
    json.dumps(js)  # serializable


def test_planning_threads_change_no_plan_and_latency_keeps_its_own(
    tmp_path: Path, tiny_dataset: Path
) -> None:
    """`eval.threads` plans the split on more cores; the per-sample results are the same
    bytes, and the latency is timed on `eval.latency_threads` whatever `threads` is."""
    import torch

    run = _trained(tmp_path, tiny_dataset)
    mcfg = MetricsConfig()
    before = torch.get_num_threads()
    got = {}
    for threads in (1, 2):
        cfg = EvalConfig(
            latency_runs=1, plot_samples=0, spread_samples=4, device="cpu",
            threads=threads, latency_threads=1,
        )  # fmt: skip
        out = tmp_path / f"eval_{threads}" / "metrics.json"
        m = evaluate(run, tiny_dataset, "test", out, cfg, mcfg)
        assert m["threads"] == threads and m["latency_threads"] == 1
        assert torch.get_num_threads() == threads  # restored after the timing
        got[threads] = (out.parent / "per_sample.parquet").read_bytes()
    torch.set_num_threads(before)
    assert got[1] == got[2]


def test_the_challenge_subset_is_scored_from_the_test_plans(
    tmp_path: Path, tiny_dataset: Path
) -> None:
    """`drift eval --split test --challenge-out`: the challenge rows' scores are those of
    the same samples in test's per-sample results, and a deterministic planner (BC)
    scores the same as when the subset is planned on its own."""
    import polars as pl
    import pyarrow.parquet as pq

    from drift.train import TrainConfig, train

    mcfg = MetricsConfig()
    cfg = EvalConfig(latency_runs=1, plot_samples=2, spread_samples=4, device="cpu")
    for model in ("drift", "bc"):
        run = tmp_path / "runs" / model
        tcfg = TrainConfig(max_steps=2, epochs=1, batch_size=8, val_every=2, val_samples=8)
        train(tiny_dataset, run, model, None, tcfg)
        t = evaluate(run, tiny_dataset, "test", run / "eval_test" / "metrics.json", cfg, mcfg,
                     [("challenge", run / "eval_challenge" / "metrics.json")])  # fmt: skip
        c = json.loads((run / "eval_challenge" / "metrics.json").read_text())
        per_t = pl.read_parquet(run / "eval_test" / "per_sample.parquet")
        per_c = pl.read_parquet(run / "eval_challenge" / "per_sample.parquet")
        ids = pq.read_table(tiny_dataset / "challenge").column("sample_id").to_pylist()
        assert sorted(per_c["sample_id"]) == sorted(ids) and c["n"] == len(ids) < t["n"]
        same = per_c.select("sample_id").join(per_t, on="sample_id", how="left")
        assert same.equals(per_c)
        assert c["split"] == "challenge" and c["plan_spread_m"] is None
        assert c["ISR"] == 100.0 * per_c["success"].mean()
        assert c["latency_s"] == t["latency_s"]
        if model == "bc":
            alone = evaluate(run, tiny_dataset, "challenge", tmp_path / "alone" / "metrics.json",
                             cfg, mcfg)  # fmt: skip
            for k in ("ISR", "PCR", "FDE", "Jerk", "LF", "PCR_line_hits", "encoder_visibility"):
                assert c[k] == alone[k], k


def test_a_subset_with_samples_outside_the_split_is_refused(
    tmp_path: Path, tiny_dataset: Path
) -> None:
    from drift.errors import DataError
    from drift.evaluate import subset_rows

    test_ids = ShardDataset(tiny_dataset, "test").sample_ids()
    rows = subset_rows(tiny_dataset, "challenge", test_ids)
    assert [test_ids[i] for i in rows] == test_ids[: len(rows)] and len(rows) == 8
    with pytest.raises(DataError, match="not in the split it is scored from"):
        subset_rows(tiny_dataset, "challenge", test_ids[4:])
    import shutil

    from drift.errors import DataNotFoundError

    bare = tmp_path / "dataset"
    shutil.copytree(tiny_dataset, bare, ignore=shutil.ignore_patterns("challenge"))
    with pytest.raises(DataNotFoundError, match=r"no \*\.parquet shards"):
        subset_rows(bare, "challenge", test_ids)
