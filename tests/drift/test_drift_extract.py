from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from drift.cli import app
from drift.data import DataConfig, load_stats
from drift.errors import DataError, DataNotFoundError
from drift.extract_samples import ExtractSampleConfig, samples_from_extract
from drift.models.registry import build_planner, save_checkpoint

if TYPE_CHECKING:
    from pathlib import Path

LIDAR_OFFSET = np.array([0.1, 0.0, 0.6])


def _extract(root: Path, duration: float = 12.0) -> Path:
    """A robot driving +x at 1 m/s past a wall at world x = 14 m (y in [-2, 2], z 0.5)."""
    folder = root / "abcd1234-drive"
    folder.mkdir(parents=True)
    t_odom = np.arange(0.0, duration, 0.02)
    n = len(t_odom)
    odom = {
        "stamp_ns": (t_odom * 1e9).astype(np.int64),
        "x": t_odom.copy(),
        "y": np.zeros(n),
        "qx": np.zeros(n),
        "qy": np.zeros(n),
        "qz": np.zeros(n),
        "qw": np.ones(n),
        "vx": np.ones(n),
        "wz": np.zeros(n),
    }
    pq.write_table(pa.table(odom), folder / "odom.parquet")
    wall = np.stack([np.full(41, 14.0), np.linspace(-2, 2, 41), np.full(41, 0.5)], 1)
    t_scan = np.arange(0.0, duration, 0.1)
    rows = {"stamp_ns": [], "frame_id": [], "x": [], "y": [], "z": []}
    for t in t_scan:
        p = wall - np.array([t, 0.0, 0.0]) - LIDAR_OFFSET  # world → lidar (no rotation)
        rows["stamp_ns"].append(round(t * 1e9))
        rows["frame_id"].append("velodyne")
        for i, c in enumerate("xyz"):
            rows[c].append(p[:, i].astype(np.float32))
    table = pa.table(
        {
            "stamp_ns": pa.array(rows["stamp_ns"], pa.int64()),
            "frame_id": pa.array(rows["frame_id"]),
            **{c: pa.array(rows[c], pa.list_(pa.float32())) for c in "xyz"},
        }
    )
    pq.write_table(table, folder / "scans.parquet")
    tf = [
        {
            "parent": "base_link",
            "child": "velodyne",
            "translation": LIDAR_OFFSET.tolist(),
            "rotation": [0.0, 0.0, 0.0, 1.0],
        }
    ]
    (folder / "tf_static.json").write_text(json.dumps(tf))
    return folder


def test_anchors_in_the_local_frame(tmp_path: Path) -> None:
    folder = _extract(tmp_path)
    rows = samples_from_extract(folder, ExtractSampleConfig(max_anchors=100), DataConfig())
    assert len(rows) > 10
    stamps = [r["stamp_ns"] for r in rows]
    assert np.all(np.diff(stamps) >= 0.33e9 - 1e6)  # resampled to 3 Hz
    for r in rows:
        t = r["stamp_ns"] * 1e-9
        assert t >= 0.9  # 1 s of velocity history
        np.testing.assert_allclose(r["points"][:, 0], 14.0 - t, atol=0.11)  # the wall, merged
        np.testing.assert_allclose(r["points"][:, 2], 0.5, atol=1e-5)
        # a wall with no ground under it: its points are the cloud's own ground, so the
        # metrics' band (height above the cloud's ground) holds none of them
        assert len(r["obstacles"]) == int(r["points_obst"].sum()) == 0
        np.testing.assert_allclose(r["points_hag"], 0.0, atol=1e-5)
        assert r["traj"].shape == (16, 2) and r["vel_hist"].shape == (10, 2)
        np.testing.assert_allclose(r["traj"][:, 1], 0.0, atol=1e-6)
        np.testing.assert_allclose(r["traj"][-1, 0], min(15.0, 12.0 - 0.02 - t), atol=0.05)
        np.testing.assert_allclose(r["vel_hist"][:, 0], 1.0)
        assert set(np.unique(r["points_frame"])) <= {0, 1, 2}


def test_extract_errors(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match=r"no scans\.parquet"):
        samples_from_extract(tmp_path)
    folder = _extract(tmp_path)
    with pytest.raises(DataError, match="no anchor has"):
        samples_from_extract(folder, ExtractSampleConfig(min_path_m=100.0))
    (folder / "odom.parquet").unlink()
    with pytest.raises(DataError, match=r"no odom\.parquet"):
        samples_from_extract(folder)


def test_cli_plan_extract(tmp_path: Path, tiny_dataset: Path) -> None:
    stats = load_stats(tiny_dataset)
    model = {
        "ssp": {"hidden": 8, "layers": 1, "max_nodes": 32, "env_dim": 16, "vel_channels": 4},
        "gtgru": {"hidden": 16, "attn_dim": 8, "k_env": 4, "t_dim": 8},
        "diffusion": {"steps": 10},
    }
    save_checkpoint(
        tmp_path / "ck", build_planner("drift", None, model, stats), {"model": "drift"}, stats
    )
    folder = _extract(tmp_path / "extract")
    out = tmp_path / "plans.mcap"
    params = tmp_path / "params.yaml"
    params.write_text("plan:\n  steps: 2\n  device: cpu\n")
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "plan",
            str(tmp_path / "ck"),
            "--extract",
            str(folder),
            "--max-anchors",
            "3",
            "--out",
            str(out),
            "--params",
            str(params),
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["anchors"] == 3
    with out.open("rb") as fh:
        topics = [ch.topic for _, ch, _ in make_reader(fh).iter_messages()]
    assert topics.count("/drift/plan") == 3 and topics.count("/drift/cloud") == 3
    # extract anchors know their odom pose: a TF per anchor, and the goal marker
    assert topics.count("/tf") == 3 and topics.count("/drift/goal") == 3
    # the root of extract folders works too, as register and label take it (issue 15)
    args = ["plan", str(tmp_path / "ck"), "--extract", str(folder.parent), "--max-anchors", "3"]
    res = runner.invoke(app, [*args, "--out", str(out), "--params", str(params)])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["anchors"] == 3
    res = runner.invoke(
        app, ["plan", str(tmp_path / "ck"), "--out", str(out), "--params", str(params)]
    )
    assert res.exit_code == 6 and "nothing to plan" in res.stderr
