"""The shard stage records whether the dataset can compare planners (DESIGN §9)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from label_world import World, make_world
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.geometry.obstacles import Clearance
from pipeline.labelling.clouds import CloudSpec
from pipeline.labelling.commands import run_label
from pipeline.labelling.config import LabelConfig, SplitConfig
from pipeline.mining.metrics import ChallengeThresholds
from pipeline.shards.build import run_shard
from pipeline.shards.commands import empty_split_warnings
from pipeline.shards.config import ShardConfig
from pipeline.shards.info import DatasetInfo, load_adequacy, load_stats
from pipeline.shards.layout import STATS_PATH
from pipeline.tools.stats import adequacy_stats

CFG = LabelConfig(goals_per_anchor=2)
SPLIT = SplitConfig(block_m=20.0)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, Path]:
    root = tmp_path_factory.mktemp("adequacy")
    # a post on the driven line that the scans show: straight lines to goals beyond it hit
    w = make_world(root, duration_s=20.0, posts=[(12.0, 0.0)])
    # labels re-planned around what their own cloud shows, as the default DAG does
    run_label(w.extract, w.register, w.map, root / "labels", CFG, SPLIT, clouds=CloudSpec())
    run_shard(root / "labels", w.extract, w.register, w.map, root / "dataset",
              ShardConfig(), ChallengeThresholds(), check=Clearance())  # fmt: skip
    return w, root


def test_stats_json_carries_adequacy_and_still_loads(built: tuple[World, Path]) -> None:
    w, root = built
    dataset = root / "dataset"
    info = DatasetInfo.load(dataset / "meta" / "info.json")
    record = load_adequacy(dataset / STATS_PATH)
    assert record is not None and record["version"] == 1
    assert set(load_stats(dataset / STATS_PATH)) >= {"traj_gt", "vel_hist"}  # readers unchanged
    labels = pq.read_table(root / "labels" / w.bag_id / "labels.parquet").to_pylist()
    by_id = {r["sample_id"]: r for r in labels}
    for split in ("train", "test"):
        entry = record["splits"][split]
        assert entry["samples"] == info.counts[split] > 0
        ids = pq.read_table(dataset / split, columns=["sample_id"]).column("sample_id")
        rows = [by_id[s] for s in ids.to_pylist()]
        places = {(r["bag_id"], *np.floor(r["anchor_pose"][:2]).astype(int)) for r in rows}
        assert entry["places"] == len(places)
        assert entry["anchors"] == len({r["stamp_ns"] for r in rows})
        assert entry["bags"] == 1 and entry["largest_bag"]["samples_share"] == 1.0
        assert sum(entry["path_length"]["counts"]) + entry["path_length"]["missing"] == len(rows)
        # the labels are checked against their own clouds: the ground truth scores clean
        gt = entry["ground_truth"]
        assert (gt["PCR"], gt["ISR"]) == (0.0, 100.0) and gt["FDE"] == pytest.approx(0, abs=1e-5)
    assert sum(record["splits"][s]["line"]["hits"] for s in ("train", "test")) > 0


def test_stats_recomputes_what_the_shard_stage_recorded(built: tuple[World, Path]) -> None:
    _, root = built
    dataset = root / "dataset"
    stored = load_adequacy(dataset / STATS_PATH)
    assert stored is not None
    again = adequacy_stats(dataset, ["train", "test"], labels=root / "labels")
    for split in ("train", "test"):
        mine, theirs = again["splits"][split], stored["splits"][split]
        for key in ("samples", "anchors", "places", "per_bag", "line", "goal_bearing"):
            assert mine[key] == theirs[key], (split, key)
        assert mine["path_length"] == theirs["path_length"]
        assert mine["ground_truth"] == pytest.approx(theirs["ground_truth"])


def test_an_empty_test_split_is_warned_about(built: tuple[World, Path], tmp_path: Path) -> None:
    w, _ = built
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG,
              SplitConfig(block_m=20.0, test_fraction=0.0))  # fmt: skip
    result = CliRunner().invoke(
        app,
        ["shard", str(tmp_path / "labels"), "--extract", str(w.extract), "--register",
         str(w.register), "--map", str(w.map), "--out", str(tmp_path / "ds")],
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["counts"]["test"] == 0
    warning = [ln for ln in result.stderr.splitlines() if "the test split is empty" in ln]
    assert len(warning) == 1, result.stderr
    assert "split.test_fraction" in warning[0] and "split.block_m" in warning[0]
    assert "re-run 'drift-data label' and 'drift-data shard'" in warning[0]
    found = CliRunner().invoke(app, ["validate", str(tmp_path / "ds"), "--min-test-places", "0"])
    assert found.exit_code == 8
    assert "problem: test/: the test split is empty" in found.stderr


def test_empty_split_warnings_name_the_setting() -> None:
    info = DatasetInfo(schema_version="1.0", counts={"train": 0, "test": 4},
                       labels_dropped={"train": 2})  # fmt: skip
    (line,) = empty_split_warnings(Path("ds"), info)
    assert line.startswith("ds: the train split is empty (2 label(s) left out by ")
    assert "split.test_fraction" in line
