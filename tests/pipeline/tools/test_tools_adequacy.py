"""Can the dataset compare planners? ``drift-data stats`` and ``validate`` (DESIGN §9)."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.parquet as pq
from dataset_factory import BAGS, N_TEST, N_TRAIN, line_hit, refresh_bytes, rows_table, write_labels
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.tools.validate import AdequacySettings, validate_dataset

if TYPE_CHECKING:
    from pathlib import Path

runner = CliRunner()
ANCHOR_COLUMNS = ["anchor_x", "anchor_y", "anchor_yaw"]


def stats_json(dataset: Path, *flags: str) -> dict[str, Any]:
    result = runner.invoke(app, ["stats", str(dataset), "--json", *flags])
    assert result.exit_code == 0, result.stderr
    out: dict[str, Any] = json.loads(result.stdout)["adequacy"]
    return out


def problems(result: Any) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.startswith("problem: ")]


def validate(dataset: Path, *flags: str) -> Any:
    return runner.invoke(app, ["validate", str(dataset), "--block-m", "50", *flags])


def distinct_goal_cells(dataset: Path, split: str) -> int:
    """Distinct (bag, 1 m cell) of goal_far moved into the odom frame, by plain Python."""
    t = pq.read_table(dataset / split / "part-00000.parquet").to_pylist()
    cells = set()
    for r in t:
        c, s = np.cos(r["anchor_yaw"]), np.sin(r["anchor_yaw"])
        gx, gy = r["goal_far"]
        x, y = r["anchor_x"] + c * gx - s * gy, r["anchor_y"] + s * gx + c * gy
        cells.add((r["bag_id"], int(np.floor(x)), int(np.floor(y))))
    return len(cells)


def test_stats_report_known_adequacy_counts(dataset: Path) -> None:
    record = stats_json(dataset)
    test, train = record["splits"]["test"], record["splits"]["train"]
    assert (test["samples"], test["anchors"], test["places"]) == (N_TEST, N_TEST, N_TEST)
    assert test["bags"] == test["worlds"] == 2
    assert test["per_bag"] == {b: {"samples": 15, "anchors": 15, "places": 15} for b in BAGS}
    assert test["largest_bag"] == {"bag_id": BAGS[0], "samples_share": 0.5, "places_share": 0.5}
    # headings 0..0.2 rad: every goal ahead, in the [0, 30) degree bin
    bearing = test["goal_bearing"]
    assert bearing["edges_deg"][0] == -180 and bearing["edges_deg"][-1] == 180
    assert bearing["counts"] == [0] * 6 + [N_TEST] + [0] * 5
    assert bearing["ahead_share"] == 1.0
    hits = sum(line_hit(i) for i in range(N_TEST))
    assert hits == 10
    assert test["line"] == {"hits": hits, "hit_rate": hits / N_TEST, "PCR": 100 * hits / N_TEST}
    assert train["line"]["hits"] == sum(line_hit(i) for i in range(N_TRAIN)) == 8
    gt = test["ground_truth"]
    assert (gt["PCR"], gt["ISR"], gt["FDE"], gt["n"]) == (0.0, 100.0, 0.0, N_TEST)
    assert test["distinct_goals_share"] == distinct_goal_cells(dataset, "test") / N_TEST
    # the shards hold no A* lengths: the path length histogram needs the labels
    assert test["path_length"] is None
    assert any("path_length unknown" in n and "--labels" in n for n in record["notes"])
    assert record["metrics"]["collision_radius"] == 0.3 and record["line_waypoints"] == 16
    table = runner.invoke(app, ["stats", str(dataset)], env={"COLUMNS": "220"})
    assert table.exit_code == 0, table.stderr
    assert "can it compare planners?" in table.stdout
    assert f"test: goal bearing per 30 deg from -180: {bearing['counts']}" in table.stdout


def test_stats_with_labels_give_path_lengths_and_places(dataset: Path, tmp_path: Path) -> None:
    write_labels(dataset, tmp_path / "labels")
    for split in ("train", "test"):
        shard = dataset / split / "part-00000.parquet"
        pq.write_table(pq.read_table(shard).drop_columns(ANCHOR_COLUMNS), shard)
    test = stats_json(dataset, "--labels", str(tmp_path / "labels"))["splits"]["test"]
    assert test["places"] == N_TEST and "from_stats_json" not in test
    # A* lengths 20..49 m in 10 m bins
    assert test["path_length"] == {
        "edges_m": [0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100],
        "counts": [0, 0, 10, 10, 10, 0, 0, 0, 0, 0, 0],
        "missing": 0,
    }


def test_stats_without_poses_take_places_from_stats_json(dataset: Path) -> None:
    for split in ("train", "test"):
        shard = dataset / split / "part-00000.parquet"
        pq.write_table(pq.read_table(shard).drop_columns(ANCHOR_COLUMNS), shard)
    test = stats_json(dataset)["splits"]["test"]
    assert test["places"] == N_TEST
    assert "_adequacy.places" in test["from_stats_json"]
    assert test["line"]["hits"] == 10  # still scored from the clouds


def test_validate_fails_a_test_split_under_the_place_minimum(dataset: Path) -> None:
    result = validate(dataset)  # the default bar: 100 places
    assert result.exit_code == 8
    found = problems(result)
    assert len(found) == 1, found
    assert found[0] == (
        "problem: test split holds 30 places (1 m cells of the anchor per bag, from the test "
        "shards), under the minimum of 100: drive longer or more routes, lower split.block_m "
        "(more, smaller test blocks), or add worlds (--min-test-places lowers the bar for a "
        "small test dataset)"
    )
    assert validate(dataset, "--min-test-places", str(N_TEST)).exit_code == 0
    assert validate(dataset, "--min-test-places", str(N_TEST + 1)).exit_code == 8
    report = validate_dataset(dataset)
    assert not report.ok
    assert validate_dataset(dataset, adequacy=AdequacySettings(min_test_places=N_TEST)).ok


def test_validate_fails_a_test_split_without_line_hits(dataset: Path) -> None:
    shard = dataset / "test" / "part-00000.parquet"
    rows = pq.read_table(shard).to_pylist()
    for r in rows:  # flatten every post to the ground: no straight line collides any more
        xyz = np.asarray(r["lidar_xyz"]).reshape(-1, 3)
        xyz[:, 2] = 0.05
        r["lidar_xyz"] = xyz.ravel().tolist()
    pq.write_table(rows_table(rows), shard)
    refresh_bytes(dataset)
    result = validate(dataset, "--min-test-places", str(N_TEST))
    assert result.exit_code == 8
    found = problems(result)
    assert (
        "problem: test split has 0 line-hit sample(s) (the straight line to goal_local collides "
        "in 0 of 30), under the minimum of 1: it cannot show avoidance; drive closer to "
        "obstacles or through clutter, add worlds with obstacles near the route, or lower "
        "split.block_m"
    ) in found
    # stats.json still records the hits the shard stage saw
    assert any("_adequacy.splits.test.line.hits is 10, the test shards give 0" in p for p in found)


def test_validate_fails_an_empty_test_split(dataset: Path) -> None:
    shard = dataset / "test" / "part-00000.parquet"
    pq.write_table(rows_table([]), shard)
    info = json.loads((dataset / "meta" / "info.json").read_text())
    info["counts"]["test"] = 0
    (dataset / "meta" / "info.json").write_text(json.dumps(info))
    refresh_bytes(dataset)
    found = problems(validate(dataset, "--min-test-places", "0"))
    assert found == [
        "problem: test/: the test split is empty; raise split.test_fraction or lower "
        "split.block_m (with split.by: bag, list split.test_bags) in params.yaml, then re-run "
        "'drift-data label' and 'drift-data shard'"
    ], found


def test_a_dataset_without_an_adequacy_record_gets_a_note(dataset: Path) -> None:
    path = dataset / "meta" / "stats.json"
    stats = json.loads(path.read_text())
    del stats["_adequacy"]
    path.write_text(json.dumps(stats))
    report = validate_dataset(dataset, adequacy=AdequacySettings(min_test_places=N_TEST))
    assert report.ok, report.problems
    assert any("no _adequacy record" in n for n in report.notes), report.notes
