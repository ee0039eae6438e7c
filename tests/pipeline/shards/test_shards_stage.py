"""``drift-data shard``: rows as DESIGN §3, round trip, reproducibility, skipping, size cap."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np
import pyarrow.parquet as pq
import pytest
from label_world import NS, World, make_world, ring_points
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import BagFormatError, IncompatibleError, InputNotFoundError, MissingDataError
from pipeline.labelling.clouds import merge_frames, voxel_centroids
from pipeline.labelling.commands import run_label
from pipeline.labelling.config import LabelConfig, SplitConfig
from pipeline.mining.metrics import ChallengeThresholds
from pipeline.shards.build import run_shard
from pipeline.shards.config import ShardConfig
from pipeline.shards.info import DatasetInfo, load_stats
from pipeline.shards.layout import CODEBASE_VERSION, INFO_PATH, STATS_PATH
from pipeline.shards.reader import ShardReader
from schemas import SchemaVersionError, check_version

if TYPE_CHECKING:
    from pathlib import Path

LIDAR_HEIGHT = 0.7  # scene_factory's extrinsic: base_link -> velodyne 0.7 m up
CFG = LabelConfig(goals_per_anchor=2)
SPLIT = SplitConfig(block_m=20.0)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, Path]:
    root = tmp_path_factory.mktemp("shard")
    w = make_world(root, duration_s=20.0)
    run_label(w.extract, w.register, w.map, root / "labels", CFG, SPLIT)
    run_shard(
        root / "labels",
        w.extract,
        w.register,
        w.map,
        root / "dataset",
        ShardConfig(),
        ChallengeThresholds(),
    )
    return w, root


def test_shards_validate_and_load_back_the_labels(built: tuple[World, Path]) -> None:
    w, root = built
    reader = ShardReader(root / "dataset")
    labels = pq.read_table(root / "labels" / w.bag_id / "labels.parquet").to_pydict()
    by_id = {sid: i for i, sid in enumerate(labels["sample_id"])}
    total = 0
    for split in ("train", "test"):
        for path in reader.files(split):
            check_version("samples", pq.ParquetFile(path).schema_arrow.metadata, str(path))
        a = reader.read(split)
        n = len(a["sample_id"])
        total += n
        assert n == reader.info.counts[split] > 0
        assert (a["split"] == split).all()
        for i, sid in enumerate(a["sample_id"]):
            j = by_id[sid]
            np.testing.assert_allclose(a["traj_gt"][i].ravel(), labels["traj_gt"][j], rtol=1e-6)
            np.testing.assert_allclose(a["vel_hist"][i].ravel(), labels["vel_hist"][j], rtol=1e-6)
            np.testing.assert_allclose(a["goal_local"][i], labels["goal_local"][j], rtol=1e-6)
            np.testing.assert_allclose(a["goal_far"][i], labels["goal_far"][j], rtol=1e-6)
            assert (labels["traj_expert"][j] is None) == bool(np.isnan(a["traj_expert"][i]).all())
        assert a["vel_hist"].shape == (n, 10, 2) and a["traj_gt"].shape == (n, 16, 2)
        for xyz, frame in zip(a["lidar_xyz"], a["lidar_frame"], strict=True):
            assert xyz.shape == (len(frame), 3) and len(frame) > 0
            assert set(np.unique(frame)) <= {0, 1, 2} and 0 in frame
            assert (np.hypot(xyz[:, 0], xyz[:, 1]) <= 30.0 + 1e-4).all()
        assert a["challenge"].dtype == bool
        assert np.isfinite(a["width_m"]).any()  # the mining metrics are wired in
    assert total == len(labels["sample_id"])


def test_lidar_frames_sit_where_the_robot_saw_them(built: tuple[World, Path]) -> None:
    _, root = built
    a = ShardReader(root / "dataset").read("train")
    xyz, frame = a["lidar_xyz"][0], a["lidar_frame"][0]
    # the ring (4 m around the LiDAR, 0.5 m below it) of the newest frame is centred on the
    # anchor, z relative to base_link; older frames are centred where the robot was then
    newest = xyz[frame == 0]
    np.testing.assert_allclose(newest[:, 2], LIDAR_HEIGHT - 0.5, atol=1e-4)
    np.testing.assert_allclose(np.hypot(newest[:, 0], newest[:, 1]).mean(), 4.0, atol=0.05)
    for f in (1, 2):
        centre = xyz[frame == f][:, :2].mean(axis=0)
        assert centre[0] < -0.2 * f and abs(centre[1]) < 0.3  # behind: the robot drives forward


def test_voxel_centroids_merge_points_of_one_voxel() -> None:
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.05, 0.07], [0.51, 0.0, 0.0]])
    out = voxel_centroids(pts, 0.1)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out[0], [0.02, 0.03, 0.04], atol=1e-6)
    xyz, fidx = merge_frames([pts, pts + 100.0], np.zeros(3), 0.0, 30.0, 0.1)
    assert len(xyz) == 2 and (fidx == 0).all()  # the far frame is cropped away


def test_meta_files(built: tuple[World, Path]) -> None:
    _, root = built
    info = json.loads((root / "dataset" / INFO_PATH).read_text())
    assert info["codebase_version"] == CODEBASE_VERSION and info["schema_version"] == "1.0"
    assert info["features"]["traj_gt"]["shape"] == [16, 2]
    assert info["bag_ids"] and info["params_hash"] and info["inputs_hash"]
    stats = load_stats(root / "dataset" / STATS_PATH)
    assert stats["goal_local"].count == info["counts"]["train"]  # over the train split only
    assert len(stats["lidar_xyz"].mean) == 3 and len(stats["vel_hist"].std) == 2
    a = ShardReader(root / "dataset").read("train")
    np.testing.assert_allclose(
        stats["traj_gt"].mean, a["traj_gt"].reshape(-1, 2).mean(axis=0), rtol=1e-5
    )
    np.testing.assert_allclose(
        stats["vel_hist"].max, a["vel_hist"].reshape(-1, 2).max(axis=0), rtol=1e-6
    )


def test_info_ignores_unknown_keys_and_refuses_other_layouts(built: tuple[World, Path]) -> None:
    _, root = built
    d = json.loads((root / "dataset" / INFO_PATH).read_text())
    d["from_the_future"] = {"x": 1}
    assert DatasetInfo.from_dict(d).counts == d["counts"]
    d["codebase_version"] = "2.0"
    with pytest.raises(IncompatibleError, match="drift-data shard --force"):
        DatasetInfo.from_dict(d)
    with pytest.raises(BagFormatError, match="no schema_version"):
        DatasetInfo.from_dict({"counts": {}})
    with pytest.raises(BagFormatError, match="bad count"):
        DatasetInfo.from_dict({"schema_version": "1.0", "counts": {"train": -1}})
    with pytest.raises(InputNotFoundError, match="not a shards directory"):
        ShardReader(root / "nowhere")


def test_reader_checks_the_schema_version(built: tuple[World, Path], tmp_path: Path) -> None:
    _, root = built
    path = ShardReader(root / "dataset").files("train")[0]
    t = pq.read_table(path)
    bad = tmp_path / "bad.parquet"
    pq.write_table(
        t.replace_schema_metadata({b"schema_version": b"9.0", b"table": b"samples"}), bad
    )
    with pytest.raises(SchemaVersionError, match="incompatible"):
        check_version("samples", pq.ParquetFile(bad).schema_arrow.metadata, str(bad))


def test_rows_are_reproducible_and_reruns_skip(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=8.0)
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    args = (tmp_path / "labels", w.extract, w.register, w.map)
    info1, skipped1 = run_shard(*args, tmp_path / "d1", ShardConfig(), ChallengeThresholds())
    info2, skipped2 = run_shard(*args, tmp_path / "d2", ShardConfig(), ChallengeThresholds())
    assert not skipped1 and not skipped2
    for split in ("train", "test"):
        for p1, p2 in zip(info1.shards[split], info2.shards[split], strict=True):
            assert pq.read_table(tmp_path / "d1" / p1).equals(pq.read_table(tmp_path / "d2" / p2))
    mtime = (tmp_path / "d1" / INFO_PATH).stat().st_mtime_ns
    _, skipped = run_shard(*args, tmp_path / "d1", ShardConfig(), ChallengeThresholds())
    assert skipped and (tmp_path / "d1" / INFO_PATH).stat().st_mtime_ns == mtime
    _, skipped = run_shard(*args, tmp_path / "d1", ShardConfig(voxel_m=0.2), ChallengeThresholds())
    assert not skipped
    _, skipped = run_shard(
        *args, tmp_path / "d1", ShardConfig(voxel_m=0.2), ChallengeThresholds(), force=True
    )
    assert not skipped


def test_shards_are_size_capped(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=8.0)
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    cap_mb = 0.02
    info, _ = run_shard(
        tmp_path / "labels",
        w.extract,
        w.register,
        w.map,
        tmp_path / "d",
        ShardConfig(max_shard_mb=cap_mb),
        ChallengeThresholds(),
    )
    files = [f for s in ("train", "test") for f in info.shards[s]]
    assert len(files) > 2
    for f in files:
        assert (tmp_path / "d" / f).stat().st_size <= cap_mb * 2**20
    rows = sum(pq.ParquetFile(tmp_path / "d" / f).metadata.num_rows for f in files)
    assert rows == sum(info.counts.values())
    assert sorted(p.name for p in (tmp_path).iterdir() if p.name.startswith(".d")) == []


def test_cli_shard_and_refusals(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=6.0)
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    runner = CliRunner()
    base = [
        "shard",
        str(tmp_path / "labels"),
        "--extract",
        str(w.extract),
        "--register",
        str(w.register),
        "--map",
        str(w.map),
        "--out",
        str(tmp_path / "ds"),
    ]
    res = runner.invoke(app, base)
    assert res.exit_code == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["counts"]["train"] + out["counts"]["test"] > 0 and out["skipped_unchanged"] is False
    res = runner.invoke(app, base)
    assert res.exit_code == 0 and json.loads(res.stdout)["skipped_unchanged"] is True
    assert "unchanged" in res.stderr
    res = runner.invoke(app, ["shard", str(tmp_path / "nolabels"), "--out", str(tmp_path / "x")])
    assert res.exit_code == 3 and "run 'drift-data label' first" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_shard_refuses_all_empty_scans(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=6.0)
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    # the extract is replaced by one whose scans are all empty after labelling
    make_world(tmp_path / "empty", duration_s=6.0, empty_scans=True)
    with pytest.raises(MissingDataError, match="every scan is empty"):
        run_shard(
            tmp_path / "labels",
            tmp_path / "empty" / "extract",
            w.register,
            w.map,
            tmp_path / "d",
            ShardConfig(),
            ChallengeThresholds(),
        )
    assert not (tmp_path / "d").exists()


def test_ring_fixture_is_what_the_test_assumes() -> None:
    ring = ring_points()
    assert np.allclose(np.hypot(ring[:, 0], ring[:, 1]), 4.0) and np.allclose(ring[:, 2], -0.5)
    assert NS == 1_000_000_000


def _gt_pcr(dataset: Path) -> dict[str, float]:
    from drift.metrics import MetricsConfig, obstacle_band, sanity_ground_truth

    reader, cfg, out = ShardReader(dataset), MetricsConfig(), {}
    for split in ("train", "test"):
        a = reader.read(split)
        if len(a["sample_id"]) == 0:
            continue
        obst = [obstacle_band(x, cfg) for x in a["lidar_xyz"]]
        out[split] = sanity_ground_truth(a["traj_gt"], a["goal_local"], obst, cfg)["PCR"]
    return out


@pytest.fixture(scope="module")
def posts_world(tmp_path_factory: pytest.TempPathFactory) -> World:
    # posts on the driven line that the scans show and the map lacks
    root = tmp_path_factory.mktemp("posts")
    return make_world(root, duration_s=20.0, posts=[(9.0, 0.0), (14.0, 0.3), (20.0, 0.0)])


def test_labels_planned_on_the_map_alone_hit_what_the_cloud_shows(
    posts_world: World, tmp_path: Path
) -> None:
    w = posts_world
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    run_shard(tmp_path / "labels", w.extract, w.register, w.map, tmp_path / "ds",
              ShardConfig(), ChallengeThresholds())  # fmt: skip
    pcr = _gt_pcr(tmp_path / "ds")
    assert max(pcr.values()) > 10.0, pcr


def test_labels_checked_against_their_own_cloud_are_replanned_to_pcr_zero(
    posts_world: World, tmp_path: Path
) -> None:
    from pipeline.geometry.obstacles import Clearance
    from pipeline.labelling.clouds import CloudSpec

    w = posts_world
    report = run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT,
                       clouds=CloudSpec())  # fmt: skip
    bag = report["bags"][w.bag_id]
    check = bag["own_cloud_check"]
    assert check["replanned"] > 0
    assert check["checked"] == sum(bag["samples"].values()) + check.get("label_hits_own_cloud", 0)
    info, _ = run_shard(tmp_path / "labels", w.extract, w.register, w.map, tmp_path / "ds",
                        ShardConfig(), ChallengeThresholds(), check=Clearance())  # fmt: skip
    assert info.labels_dropped == {"train": 0, "test": 0}
    assert _gt_pcr(tmp_path / "ds") == {"train": 0.0, "test": 0.0}


def test_shard_check_leaves_out_and_counts_colliding_labels(
    posts_world: World, tmp_path: Path
) -> None:
    from pipeline.geometry.obstacles import Clearance

    w = posts_world
    run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    args = (tmp_path / "labels", w.extract, w.register, w.map)
    kept, _ = run_shard(*args, tmp_path / "all", ShardConfig(), ChallengeThresholds())
    info, _ = run_shard(*args, tmp_path / "ds", ShardConfig(), ChallengeThresholds(),
                        check=Clearance())  # fmt: skip
    dropped = info.labels_dropped
    assert sum(dropped.values()) > 0
    assert {s: info.counts[s] + dropped[s] for s in dropped} == kept.counts
    assert DatasetInfo.load(tmp_path / "ds" / INFO_PATH).labels_dropped == dropped
    # what is left scores PCR 0 (a split can be left empty here: the posts stand on the
    # driven line, so without re-planning most labels run into them)
    pcr = _gt_pcr(tmp_path / "ds")
    assert pcr and set(pcr.values()) == {0.0}


def test_clearance_reads_the_metrics_section() -> None:
    from pipeline.geometry.obstacles import Clearance

    c = Clearance.from_metrics({"collision_radius": 0.25, "obstacle_z_min": 0.1, "dt": 0.2})
    assert c.collision_radius == 0.25 and c.band.z_min == 0.1
    assert c.band.z_max == Clearance().band.z_max and c.densify_m == Clearance().densify_m
