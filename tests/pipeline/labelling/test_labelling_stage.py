"""``drift-data label`` on hand-built bags: anchors, goals, labels, split, report, refusals."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from label_world import NS, World, corridor_map, make_world
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import MissingDataError
from pipeline.grids.occupancy_map import OccupancyMap
from pipeline.io.extracted import ExtractFolder
from pipeline.labelling.anchors import select_anchors
from pipeline.labelling.astar import polyline_clear
from pipeline.labelling.commands import run_label
from pipeline.labelling.config import LabelConfig, SplitConfig
from pipeline.labelling.inputs import load_poses
from pipeline.labelling.planner import to_world
from pipeline.labelling.split import BlockSplit, block_keys
from schemas import check_version

REAL = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real"
SICK = REAL / "sick_scan_xd-rms-lms" / "rms_1xxx_lms_1xx_movement_off.bag"

# a small, fast configuration: 20 m blocks so a 30 s drive crosses several
CFG = LabelConfig(goals_per_anchor=2)
SPLIT = SplitConfig(block_m=20.0)


def dense_world_clear(occ: OccupancyMap, line: np.ndarray, step_m: float = 0.01) -> bool:
    """Independent densified check: a point every ``step_m`` along the polyline."""
    for p, q in itertools.pairwise(line):
        n = max(int(np.ceil(np.linalg.norm(q - p) / step_m)), 1) + 1
        cells = occ.world_to_cell(p + (q - p) * np.linspace(0, 1, n)[:, None])
        if occ.lethal[cells[:, 0], cells[:, 1]].any():
            return False
    return True


def read_labels(out: Path, bag_id: str) -> dict[str, np.ndarray]:
    path = out / bag_id / "labels.parquet"
    pf = pq.ParquetFile(path)
    check_version("labels", pf.schema_arrow.metadata, str(path))
    t = pf.read()
    d: dict[str, np.ndarray] = {}
    for name in t.column_names:
        col = t.column(name).to_pylist()
        d[name] = (
            np.array(
                [
                    np.nan * np.ones(16 if name == "expert_dt" else 32) if v is None else v
                    for v in col
                ]
            )
            if name in ("traj_expert", "expert_dt")
            else np.array(col)
        )
    return d


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, Path, dict]:
    root = tmp_path_factory.mktemp("label")
    w = make_world(root, duration_s=30.0)
    report = run_label(w.extract, w.register, w.map, root / "labels", CFG, SPLIT)
    return w, root / "labels", report


def test_every_label_has_16_points_off_lethal_and_at_most_15_m(
    labelled: tuple[World, Path, dict],
) -> None:
    w, out, _ = labelled
    d = read_labels(out, w.bag_id)
    assert len(d["traj_gt"]) > 50
    for pose, traj in zip(d["anchor_pose"], d["traj_gt"], strict=True):
        local = traj.reshape(16, 2)
        line = np.vstack([pose[None, :2], to_world(pose, local)])
        assert polyline_clear(w.occ.lethal, w.occ.origin, w.occ.resolution, line)
        assert dense_world_clear(w.occ, line)
        arc = np.linalg.norm(np.diff(np.vstack([[0, 0], local]), axis=0), axis=1).sum()
        assert arc <= 15.0 + 1e-3
    np.testing.assert_allclose(d["goal_local"], d["traj_gt"][:, -2:])
    assert (d["astar_length_m"] > 0).all()


def test_goals_follow_the_protocol(labelled: tuple[World, Path, dict]) -> None:
    w, out, _ = labelled
    d = read_labels(out, w.bag_id)
    dist = np.linalg.norm(d["goal_far"], axis=1)
    train, test = d["split"] == "train", d["split"] == "test"
    assert train.any() and test.any()
    assert (dist[train] <= CFG.train_goal_max_m + 0.1).all()
    assert (dist[test] > CFG.test_goal_min_m - 0.1).all()
    # goals are free, reachable cells of the map
    for pose, g in zip(d["anchor_pose"], d["goal_far"], strict=True):
        cell = w.occ.world_to_cell(to_world(pose, g))
        assert w.occ.grid[cell[0], cell[1]] == 0 and not w.occ.lethal[cell[0], cell[1]]


def test_train_and_test_are_disjoint_in_space(labelled: tuple[World, Path, dict]) -> None:
    w, out, _ = labelled
    d = read_labels(out, w.bag_id)
    poses = d["anchor_pose"]
    split = BlockSplit.for_anchors(poses[:, :2], SPLIT)
    assert split.test_blocks
    train = d["split"] == "train"
    assert not split.is_test(poses[train, :2]).any()
    assert split.is_test(poses[~train, :2]).all()
    for pose, traj in zip(poses[train], d["traj_gt"][train], strict=True):
        local = np.vstack([[0, 0], traj.reshape(16, 2)])
        dense = np.concatenate([np.linspace(a, b, 20) for a, b in itertools.pairwise(local)])
        assert not split.is_test(to_world(pose, dense)).any()
        assert not split.is_test(to_world(pose, dense)).any()
    # the goals of train samples are not in test blocks either
    goals = np.stack(
        [to_world(p, g) for p, g in zip(poses[train], d["goal_far"][train], strict=True)]
    )
    assert not split.is_test(goals).any()
    assert set(map(tuple, block_keys(poses[train, :2], SPLIT.block_m))).isdisjoint(
        split.test_blocks
    )


def test_report_counts(labelled: tuple[World, Path, dict]) -> None:
    w, out, report = labelled
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == report
    bag = report["bags"][w.bag_id]
    d = read_labels(out, w.bag_id)
    assert bag["samples"]["train"] == int((d["split"] == "train").sum())
    assert bag["samples"]["test"] == int((d["split"] == "test").sum())
    assert report["totals"]["train"] == bag["samples"]["train"]
    assert bag["anchors"] > 0 and bag["anchors_considered"] >= bag["anchors"]
    assert "unreachable_goals_resampled" in bag and "anchors_dropped" in bag
    assert (out / w.bag_id / "labels.png").stat().st_size > 10_000


def test_expert_is_the_driven_future(labelled: tuple[World, Path, dict]) -> None:
    w, out, _ = labelled
    d = read_labels(out, w.bag_id)
    has = np.isfinite(d["traj_expert"]).all(axis=1)
    assert has.any() and (~has).any()  # the last 15 s of the drive have no expert
    # the robot drives at 1 m/s: the k-th expert waypoint is reached after ~15 k / 16 s
    dt = d["expert_dt"][has]
    np.testing.assert_allclose(dt[:, -1], 15.0, atol=0.8)
    assert (np.diff(dt, axis=1) > 0).all()
    ex = d["traj_expert"][has].reshape(-1, 16, 2)
    assert (ex[:, -1, 0] > 12.0).all()  # mostly straight ahead in the local frame


def test_rerun_skips_and_force_redoes(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=12.0)
    out = tmp_path / "labels"
    first = run_label(w.extract, w.register, w.map, out, CFG, SPLIT)
    table1 = pq.read_table(out / w.bag_id / "labels.parquet")
    again = run_label(w.extract, w.register, w.map, out, CFG, SPLIT)
    assert again["bags"][w.bag_id]["skipped_unchanged"] is True
    assert again["totals"] == first["totals"]
    forced = run_label(w.extract, w.register, w.map, out, CFG, SPLIT, force=True)
    assert forced["bags"][w.bag_id]["skipped_unchanged"] is False
    table2 = pq.read_table(out / w.bag_id / "labels.parquet")
    assert table1.equals(table2)  # same inputs + seed -> identical rows
    other = run_label(
        w.extract, w.register, w.map, out, LabelConfig(goals_per_anchor=2, seed=5), SPLIT
    )
    assert other["bags"][w.bag_id]["skipped_unchanged"] is False
    assert not pq.read_table(out / w.bag_id / "labels.parquet").equals(table1)


def test_split_by_bag(tmp_path: Path) -> None:
    a = make_world(tmp_path, duration_s=8.0, bag_id="aaaa0000_one")
    make_world(tmp_path, duration_s=8.0, bag_id="bbbb1111_two")
    cfg = SplitConfig(by="bag", test_bags=["two"])
    report = run_label(a.extract, a.register, a.map, tmp_path / "labels", CFG, cfg)
    assert report["bags"]["aaaa0000_one"]["samples"]["test"] == 0
    assert report["bags"]["bbbb1111_two"]["samples"]["train"] == 0
    assert report["bags"]["bbbb1111_two"]["samples"]["test"] > 0


# ---- anchors -------------------------------------------------------------------


def anchors_of(w: World, cfg: LabelConfig = CFG):  # type: ignore[no-untyped-def]
    folder = ExtractFolder(w.extract / w.bag_id)
    poses = load_poses(w.register / w.bag_id, len(folder.scan_stamps))
    return select_anchors(
        str(folder.path), folder.scan_stamps, folder.scan_n_points, folder.odom(), poses, cfg
    )


def test_anchor_rules(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=10.0)
    an = anchors_of(w)
    t = an.stamp_ns / NS
    # 10 Hz scans picked nearest to a 3 Hz grid: spacings of 0.3 or 0.4 s, 1/3 s on average
    assert np.isin(np.round(np.diff(t), 3), [0.3, 0.4]).all()
    assert np.diff(t).mean() == pytest.approx(1 / 3, abs=0.02)
    # frames newest first, within 1.5 s, the anchor's own scan first
    span = (w.scan_stamps[an.frames[:, 0]] - w.scan_stamps[an.frames[:, -1]]) / NS
    assert (span <= 1.5).all() and (np.diff(an.frames, axis=1) < 0).all()
    np.testing.assert_array_equal(w.scan_stamps[an.frames[:, 0]], an.stamp_ns)
    # 0.9 s of velocity history before the first anchor (odometry starts with the scans)
    assert t[0] - w.scan_stamps[0] / NS >= 0.9 - 1e-9
    assert an.vel_hist.shape == (len(an), 10, 2)
    np.testing.assert_allclose(an.vel_hist[:, :, 0], 1.0, atol=0.02)  # 1 m/s forward


def test_odometry_gap_drops_and_counts_anchors(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=40.0, odom_gap=(12.0, 12.6))
    an = anchors_of(w)
    assert an.dropped["odom_gap"] > 0
    t = (an.stamp_ns - w.scan_stamps[0]) / NS
    hist = CFG.vel_history_s
    # no kept anchor's history overlaps the gap, and none whose expert future spans it
    assert not ((t - hist < 12.6) & (t > 12.0)).any()
    has = np.isfinite(an.expert_dt).all(axis=1)
    end = t + np.where(has, an.expert_dt[:, -1], np.inf)
    assert not ((t < 12.0) & (end > 12.0)).any()


def test_gap_poses_are_dropped(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=10.0, gap_poses=(4.0, 5.0))
    an = anchors_of(w)
    assert an.dropped["pose_gap"] > 0
    t = (an.stamp_ns - w.scan_stamps[0]) / NS
    assert not ((t >= 4.0) & (t <= 5.0)).any()


def test_too_short_bag_says_how_long_it_must_be(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=0.6)
    with pytest.raises(MissingDataError, match=r"too short for any anchor .*at least 1\.\d s"):
        anchors_of(w)


def test_no_free_space_around_the_robot(tmp_path: Path) -> None:
    occ = corridor_map()
    blocked = OccupancyMap(
        occ.grid, np.ones_like(occ.lethal), occ.cost, occ.origin, occ.resolution, occ.inflation_m
    )
    w = make_world(tmp_path, duration_s=5.0, occ=blocked)
    with pytest.raises(MissingDataError, match="no free space around the robot"):
        run_label(w.extract, w.register, w.map, tmp_path / "labels", CFG, SPLIT)
    assert not (tmp_path / "labels" / w.bag_id / "labels.parquet").exists()


# ---- refusals through the CLI -----------------------------------------------------


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(app, list(args))


def test_cli_refuses_extract_without_odometry(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=5.0, with_odom=False)
    res = invoke(
        "label",
        str(w.extract),
        "--register",
        str(w.register),
        "--map",
        str(w.map),
        "--out",
        str(tmp_path / "labels"),
    )
    assert res.exit_code == 6
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert w.bag_id in lines[0] and "no motion source" in lines[0]


def test_cli_refuses_all_empty_scans(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=5.0, empty_scans=True)
    res = invoke(
        "label",
        str(w.extract),
        "--register",
        str(w.register),
        "--map",
        str(w.map),
        "--out",
        str(tmp_path / "labels"),
    )
    assert res.exit_code == 6
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and w.bag_id in lines[0] and "every scan is empty" in lines[0]
    assert not (tmp_path / "labels" / w.bag_id).exists()


def test_cli_refuses_the_real_sick_bag_without_motion(tmp_path: Path) -> None:
    res = invoke("extract", str(SICK), "--out", str(tmp_path / "extract"))
    assert res.exit_code == 0, res.stderr
    res = invoke(
        "label",
        str(tmp_path / "extract"),
        "--register",
        str(tmp_path / "register"),
        "--map",
        str(tmp_path / "map"),
        "--out",
        str(tmp_path / "labels"),
    )
    assert res.exit_code == 6
    line = res.stderr.strip().splitlines()[-1]
    assert (
        line.startswith("error: ")
        and "rms_1xxx_lms_1xx_movement_off" in line
        and "no motion source" in line
    )


def test_cli_label_writes_outputs_and_json(tmp_path: Path) -> None:
    w = make_world(tmp_path, duration_s=6.0)
    params = tmp_path / "params.yaml"
    params.write_text("label:\n  goals_per_anchor: 1\nsplit:\n  block_m: 20.0\n")
    res = invoke(
        "label",
        str(w.extract),
        "--register",
        str(w.register),
        "--map",
        str(w.map),
        "--out",
        str(tmp_path / "labels"),
        "--params",
        str(params),
    )
    assert res.exit_code == 0, res.stderr
    totals = json.loads(res.stdout)
    assert totals["train"] + totals["test"] > 0
    assert (tmp_path / "labels" / w.bag_id / "labels.parquet").is_file()
    missing = invoke("label", str(tmp_path / "nope"), "--out", str(tmp_path / "l2"))
    assert missing.exit_code == 3 and "no such folder" in missing.stderr
