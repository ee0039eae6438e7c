from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
import yaml
from mcap.reader import make_reader
from typer.testing import CliRunner

from drift import metrics as M
from drift.cli import app
from drift.data import ShardDataset, collate, load_stats
from drift.models.registry import build_planner
from drift.train import lr_factor, train_config

ROOT = Path(__file__).resolve().parents[2]

TINY_MODEL = {
    "ssp": {"hidden": 16, "layers": 2, "max_nodes": 64, "env_dim": 32, "vel_channels": 8},
    "gtgru": {"hidden": 32, "attn_dim": 16, "k_env": 8, "t_dim": 16},
    "diffusion": {"steps": 20},
}


def _shipped(preset: str = "quick") -> Any:
    """The train config a `dvc repro` row gets: params.yaml's train section and preset."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    return train_config(params["train"], preset)


def test_overfits_a_few_line_hit_samples_with_the_shipped_config(tiny_dataset: Path) -> None:
    """DRIFT as `dvc repro` builds it (the quick preset's model and loss, target_anchor
    off) fits four samples whose straight line to the goal hits a post: it reaches their
    goals and goes round the posts."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        cfg = _shipped()
        ds = ShardDataset(tiny_dataset, "train", dataclasses.replace(cfg.data, augment=False))
        mcfg = M.MetricsConfig()
        rows = [ds[i] for i in range(len(ds))]
        goal = np.stack([r["goal"] for r in rows])
        line = M.collisions(M.straight_line(goal), [r["obstacles"] for r in rows], 0.3)
        hits = [r for r, h in zip(rows, line, strict=True) if h][:4]
        assert len(hits) == 4
        batch = collate(hits)
        rep = {k: v.repeat(4, *([1] * (v.dim() - 1))) for k, v in batch.items()}
        model_cfg = {**cfg.model, "loss": dataclasses.asdict(cfg.loss)}
        assert model_cfg["target_anchor"] is False
        p = build_planner("drift", None, model_cfg, load_stats(tiny_dataset))
        steps = 300
        opt = torch.optim.AdamW(p.parameters(), lr=1e-2, weight_decay=0.0)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: 0.5 * (1 + math.cos(math.pi * s / steps))
        )
        for step in range(steps):
            p.train()
            loss = p.loss(rep, cfg.loss.stage(1 if step < steps // 2 else 2))["loss"]
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(p.parameters(), 1.0)
            opt.step()
            sched.step()
        p.eval()
        plan = p.sample(batch, steps=10, generator=torch.Generator().manual_seed(0)).numpy()
        fde = M.fde(plan, batch["goal"].numpy())
        # every one a success by the metric's own rule (FDE < 0.5 m and no collision)
        assert float(fde.max()) < M.MetricsConfig().success_fde_m, fde
        obst = [r["obstacles"] for r in hits]
        collided = M.collisions(plan, obst, mcfg.collision_radius, mcfg.densify_m)
        assert not collided.any(), collided
    finally:
        torch.set_num_threads(threads)


def test_train_config_merges_preset_and_overrides() -> None:
    section = {
        "preset": "quick",
        "lr": 0.1,
        "loss": {"coll": 2.0},
        "presets": {"quick": {"epochs": 3, "loss": {"smooth": 0.5}}, "paper": {"epochs": 99}},
        "model": {"ssp": {"hidden": 8, "k": 4}},
        "models": {"bc": {"ssp": {"hidden": 4}}},
    }
    cfg = train_config(section, max_steps=7, device=None)
    assert cfg.epochs == 3 and cfg.lr == 0.1 and cfg.max_steps == 7 and cfg.device == "auto"
    assert cfg.loss.coll == 2.0 and cfg.loss.smooth == 0.5
    assert train_config(section, "paper").epochs == 99
    assert cfg.model == {"ssp": {"hidden": 8, "k": 4}} and cfg.models["bc"] == {
        "ssp": {"hidden": 4}
    }
    from drift.errors import DataError

    with pytest.raises(DataError, match="unknown train preset"):
        train_config(section, "huge")


def test_lr_schedule() -> None:
    assert lr_factor(0, 10, 100, 0.1) == pytest.approx(0.1)
    assert lr_factor(9, 10, 100, 0.1) == pytest.approx(1.0)
    assert lr_factor(100, 10, 100, 0.1) == pytest.approx(0.1)
    assert 0.1 < lr_factor(50, 10, 100, 0.1) < 1.0


@pytest.fixture()
def params(tmp_path: Path) -> Path:
    p = tmp_path / "params.yaml"
    p.write_text(
        yaml.safe_dump(
            {
                "metrics": {"dt": 0.1, "collision_radius": 0.3, "success_fde_m": 0.5},
                "train": {
                    "preset": "quick",
                    "presets": {
                        "quick": {
                            "epochs": 2,
                            "stage1_epochs": 1,
                            "batch_size": 8,
                            "warmup_steps": 2,
                            "val_every": 3,
                            "val_samples": 8,
                            "val_steps": 2,
                            "checkpoint_every": 3,
                            "device": "cpu",
                            "threads": 1,
                            "model": TINY_MODEL,
                        }
                    },
                },
                "eval": {
                    "steps": 2,
                    "batch_size": 16,
                    "latency_runs": 2,
                    "plot_samples": 4,
                    "device": "cpu",
                },
                "plan": {"steps": 2, "device": "cpu"},
            }
        )
    )
    return p


def test_cli_train_eval_plan(tmp_path: Path, tiny_dataset: Path, params: Path) -> None:
    runner = CliRunner()
    run = tmp_path / "runs" / "drift"
    res = runner.invoke(
        app,
        [
            "train",
            str(tiny_dataset),
            "--out",
            str(run),
            "--max-steps",
            "4",
            "--params",
            str(params),
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 4 and summary["samples_per_s"] > 0
    for f in ("model.pt", "config.json", "stats.json", "last.pt"):
        assert (run / f).is_file()
    assert (run / "dvclive" / "metrics.json").is_file()
    assert (run / "dvclive" / "plots" / "metrics" / "train" / "loss.tsv").is_file()
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"] == "drift" and cfg["step"] == 4 and cfg["ablate"] is None

    res = runner.invoke(
        app,
        [
            "train",
            str(tiny_dataset),
            "--out",
            str(run),
            "--max-steps",
            "6",
            "--resume",
            "--params",
            str(params),
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads((run / "config.json").read_text())["step"] == 6

    out = run / "eval_test" / "metrics.json"
    res = runner.invoke(
        app,
        [
            "eval",
            str(run),
            str(tiny_dataset),
            "--split",
            "test",
            "--out",
            str(out),
            "--params",
            str(params),
        ],
    )
    assert res.exit_code == 0, res.output
    m = json.loads(out.read_text())
    keys = {
        "model",
        "ablate",
        "split",
        "n",
        "FDE",
        "LF",
        "LF_abs_dev",
        "Jerk",
        "jerk_dt",
        "PCR",
        "ISR",
        "latency_s",
        "latency_device",
        "latency_threads",
        "sampler",
        "steps",
    }
    assert keys <= set(m) and m["n"] == 16 and m["split"] == "test" and m["steps"] == 2
    per = pq.read_table(out.parent / "per_sample.parquet")
    assert (
        per.column_names == ["sample_id", "fde", "collided", "success", "jerk", "lf", "line_hits"]
        and per.num_rows == 16
    )
    assert (out.parent / "trajectories.png").stat().st_size > 1000
    # the same seed gives the same numbers
    res2 = runner.invoke(
        app,
        [
            "eval",
            str(run),
            str(tiny_dataset),
            "--split",
            "test",
            "--out",
            str(tmp_path / "m2.json"),
            "--params",
            str(params),
        ],
    )
    assert res2.exit_code == 0 and json.loads((tmp_path / "m2.json").read_text())["FDE"] == m["FDE"]

    mcap = tmp_path / "plans.mcap"
    png = tmp_path / "plans.png"
    res = runner.invoke(
        app,
        [
            "plan",
            str(run),
            "--dataset",
            str(tiny_dataset),
            "--samples",
            "test-00001,train-00002",
            "--out",
            str(mcap),
            "--png",
            str(png),
            "--params",
            str(params),
        ],
    )
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 1000
    with mcap.open("rb") as fh:
        reader = make_reader(fh)
        topics = [(ch.topic, sc.name) for sc, ch, _ in reader.iter_messages()]
    assert topics.count(("/drift/cloud", "sensor_msgs/msg/PointCloud2")) == 2
    assert topics.count(("/drift/plan", "nav_msgs/msg/Path")) == 2
    assert topics.count(("/drift/gt", "nav_msgs/msg/Path")) == 2
    assert topics.count(("/drift/goal", "visualization_msgs/msg/Marker")) == 2
    # the shards store no anchor pose: no TF for dataset samples
    assert not any(t == "/tf" for t, _ in topics)
    refined = tmp_path / "refined.mcap"
    args = ["plan", str(run), "--dataset", str(tiny_dataset), "--samples", "test-00001"]
    res = runner.invoke(app, [*args, "--out", str(refined), "--refine", "--params", str(params)])
    assert res.exit_code == 0, res.output
    assert refined.stat().st_size > 0


def test_plan_messages_decode(tmp_path: Path) -> None:
    import numpy as np
    from rosbags.typesys import Stores, get_typestore

    from drift.plan import write_mcap

    pts = np.random.default_rng(0).normal(size=(30, 3)).astype(np.float32)
    traj = M.straight_line(np.array([[4.0, 1.0]]))[0]
    pose = np.array([10.0, -2.0, np.pi / 2])
    # two goals of one anchor (the same stamp), then the next anchor 5 ms later
    rows = [
        {"sample_id": f"s{i}", "stamp_ns": ns, "points": pts, "plan": traj, "gt": traj,
         "goal": traj[-1], "anchor_pose": pose}
        for i, ns in enumerate((5_000_000_001, 5_000_000_001, 5_005_000_001))
    ]  # fmt: skip
    write_mcap(tmp_path / "p.mcap", rows)
    store = get_typestore(Stores.ROS2_HUMBLE)
    with (tmp_path / "p.mcap").open("rb") as fh:
        msgs = [(ch.topic, m) for _, ch, m in make_reader(fh).iter_messages()]
    first = dict(reversed(msgs))  # each topic's first message
    cloud = store.deserialize_cdr(first["/drift/cloud"].data, "sensor_msgs/msg/PointCloud2")
    np.testing.assert_array_equal(np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 3), pts)
    path = store.deserialize_cdr(first["/drift/plan"].data, "nav_msgs/msg/Path")
    assert (
        len(path.poses) == 17 and path.header.stamp.sec == 5 and path.header.frame_id == "base_link"
    )
    assert path.poses[-1].pose.position.x == pytest.approx(4.0)
    goal = store.deserialize_cdr(first["/drift/goal"].data, "visualization_msgs/msg/Marker")
    assert goal.header.frame_id == "base_link" and goal.type == goal.SPHERE
    assert (goal.pose.position.x, goal.pose.position.y) == pytest.approx((4.0, 1.0))
    tf = store.deserialize_cdr(first["/tf"].data, "tf2_msgs/msg/TFMessage").transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    assert (tf.transform.translation.x, tf.transform.translation.y) == (10.0, -2.0)
    assert tf.transform.rotation.z == pytest.approx(np.sqrt(0.5))
    # every sample has its own log time, 10 ms apart where stamps collide or crowd
    plans = [m for t, m in msgs if t == "/drift/plan"]
    assert [m.log_time for m in plans] == [5_000_000_001, 5_010_000_001, 5_020_000_001]
    for m in plans:
        head = store.deserialize_cdr(m.data, "nav_msgs/msg/Path").header.stamp
        assert head.sec * 10**9 + head.nanosec == m.log_time


def test_cli_errors(tmp_path: Path, tiny_dataset: Path, params: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(
        app,
        ["train", str(tmp_path / "nope"), "--out", str(tmp_path / "r"), "--params", str(params)],
    )
    assert res.exit_code == 3 and res.stderr.startswith("error: ") and "Traceback" not in res.stderr
    res = runner.invoke(app, ["eval", str(tmp_path), str(tiny_dataset), "--params", str(params)])
    assert res.exit_code == 3 and "not a checkpoint folder" in res.stderr
    res = runner.invoke(
        app,
        [
            "train",
            str(tiny_dataset),
            "--out",
            str(tmp_path / "r2"),
            "--resume",
            "--params",
            str(params),
        ],
    )
    # nothing there is a missing input (3), not an incompatible checkpoint (7)
    assert res.exit_code == 3 and "nothing to resume" in res.stderr
    res = runner.invoke(
        app,
        [
            "train",
            str(tiny_dataset),
            "--out",
            str(tmp_path / "r3"),
            "--params",
            str(tmp_path / "missing.yaml"),
        ],
    )
    assert res.exit_code == 3 and "params file not found" in res.stderr
    if not torch.cuda.is_available():
        res = runner.invoke(
            app,
            [
                "train",
                str(tiny_dataset),
                "--out",
                str(tmp_path / "r4"),
                "--device",
                "cuda",
                "--params",
                str(params),
            ],
        )
        assert res.exit_code == 6 and "no CUDA device" in res.stderr


def test_plan_unknown_sample(tmp_path: Path, tiny_dataset: Path, params: Path) -> None:
    from drift.models.registry import save_checkpoint

    stats = load_stats(tiny_dataset)
    save_checkpoint(
        tmp_path / "ck", build_planner("drift", None, TINY_MODEL, stats), {"model": "drift"}, stats
    )
    res = CliRunner().invoke(
        app,
        [
            "plan",
            str(tmp_path / "ck"),
            "--dataset",
            str(tiny_dataset),
            "--samples",
            "nope-1",
            "--out",
            str(tmp_path / "x.mcap"),
            "--params",
            str(params),
        ],
    )
    assert res.exit_code == 6 and "no sample with id nope-1" in res.stderr
