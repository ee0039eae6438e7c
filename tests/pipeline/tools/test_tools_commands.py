"""``drift-data validate``, ``stats`` and ``show`` on a fabricated dataset."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_factory import N_TEST, N_TRAIN, refresh_bytes, rows_table
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ExitCode, InputNotFoundError
from pipeline.tools.validate import AdequacySettings, validate_dataset

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

runner = CliRunner()


def edit_rows(shard: Path, edit: Callable[[list[dict[str, Any]]], None]) -> None:
    """Rewrite a shard by hand (keeping our schema and metadata), as a user might."""
    rows = pq.read_table(shard).to_pylist()
    edit(rows)
    pq.write_table(rows_table(rows), shard)


# the fabricated dataset's split blocks; pinned so the tests do not follow params.yaml
BLOCK_M = "50"
# the fabricated test split holds N_TEST places, under the default bar of 100: the tests of
# other checks lower it explicitly
SMALL = AdequacySettings(min_test_places=N_TEST)
SMALL_FLAGS = ["--min-test-places", str(N_TEST)]


def validate(dataset: Path, *flags: str) -> Any:
    return runner.invoke(
        app, ["validate", str(dataset), "--block-m", BLOCK_M, *SMALL_FLAGS, *flags]
    )


def problems(result: Any) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.startswith("problem: ")]


def test_a_clean_dataset_is_valid(dataset: Path) -> None:
    result = validate(dataset)
    assert result.exit_code == 0, result.stderr
    assert f"train {N_TRAIN}, test {N_TEST} rows" in result.stderr
    report = validate_dataset(dataset, adequacy=SMALL)
    assert report.ok and not report.notes


def test_a_rewritten_test_shard_no_longer_matches_info(dataset: Path) -> None:
    def nudge(rows: list[dict[str, Any]]) -> None:
        rows[3]["goal_far"][0] += 0.5  # test rows do not enter stats.json

    edit_rows(dataset / "test" / "part-00000.parquet", nudge)
    found = problems(validate(dataset))
    assert len(found) == 1, found
    assert "meta/info.json: bytes.test is" in found[0]
    assert "they were rewritten after 'drift-data shard --force' made them" in found[0]


def test_info_lists_every_shard(dataset: Path) -> None:
    shard = dataset / "test" / "part-00000.parquet"
    shard.rename(dataset / "test" / "part-00001.parquet")
    found = problems(validate(dataset))
    assert any(
        "shards.test lists ['test/part-00000.parquet'], the folder holds "
        "['test/part-00001.parquet']" in p
        for p in found
    ), found


def test_a_hand_edited_value_breaks_the_stats(dataset: Path) -> None:
    def nudge(rows: list[dict[str, Any]]) -> None:
        rows[3]["vel_hist"][5] += 0.25

    edit_rows(dataset / "train" / "part-00000.parquet", nudge)
    result = validate(dataset)
    assert result.exit_code == 8
    found = problems(result)
    assert any("stats.json: vel_hist.mean" in p for p in found), found
    assert result.stderr.strip().splitlines()[-1].startswith("error: ")
    assert f"{len(found)} problem(s) found" in result.stderr.strip().splitlines()[-1]


def test_nan_and_shape_problems_are_listed(dataset: Path) -> None:
    def corrupt(rows: list[dict[str, Any]]) -> None:
        rows[2]["traj_gt"][7] = float("nan")
        rows[4]["lidar_frame"] = rows[4]["lidar_frame"][:-1]
        rows[5]["goal_local"] = [0.0, 0.0]
        rows[6]["traj_gt"][20] += 9.0  # a jump between waypoints
        rows[7]["clutter"] = float("inf")

    edit_rows(dataset / "test" / "part-00000.parquet", corrupt)
    found = problems(validate(dataset))
    joined = "\n".join(found)
    assert "test/part-00000.parquet: 'traj_gt' holds NaN or inf in 1 row(s) (rows 2)" in joined
    assert "'clutter' holds NaN or inf in 1 row(s) (rows 7)" in joined
    assert "'lidar_xyz' is not 3 x len('lidar_frame') values in 1 row(s) (rows 4)" in joined
    assert "'goal_local' is not the last 'traj_gt' waypoint in" in joined
    assert (
        "'traj_gt' waypoints are not evenly spaced by arc length (a jump) in 1 row(s) (rows 6)"
        in joined
    )


def test_a_winding_path_evenly_spaced_by_arc_is_valid(dataset: Path) -> None:
    """Chords across bends are shorter than the arc step: not a jump (issue 12)."""
    from pipeline.labelling.astar import cut_and_resample

    s = np.linspace(0.0, 14.0, 4000)
    zigzag = np.stack([s, 0.8 * np.sin(3.0 * s)], axis=1)  # a label weaving through clutter
    wp = cut_and_resample(zigzag, 15.0, 16)
    chords = np.linalg.norm(np.diff(np.vstack([[0.0, 0.0], wp]), axis=0), axis=1)
    assert chords.max() / chords.mean() > 1 + 0.05  # what the old test called a jump

    def winding(rows: list[dict[str, Any]]) -> None:
        rows[3]["traj_gt"] = wp.ravel().tolist()
        rows[3]["goal_local"] = wp[-1].tolist()

    edit_rows(dataset / "test" / "part-00000.parquet", winding)
    assert not [p for p in problems(validate(dataset)) if "evenly spaced" in p]

    def moved(rows: list[dict[str, Any]]) -> None:
        bad = wp.copy()
        bad[8] += [0.0, 1.5]  # one waypoint 1.5 m off the path
        rows[3]["traj_gt"] = bad.ravel().tolist()

    edit_rows(dataset / "test" / "part-00000.parquet", moved)
    assert "(a jump) in 1 row(s) (rows 3)" in "\n".join(problems(validate(dataset)))


def test_a_wrong_length_list_is_caught(dataset: Path) -> None:
    shard = dataset / "test" / "part-00000.parquet"
    t = pq.read_table(shard)
    gt = t.column("traj_gt").to_pylist()
    gt[1] = gt[1][:30]
    i = t.schema.get_field_index("traj_gt")
    t = t.set_column(
        i, pa.field("traj_gt", pa.list_(pa.float32())), pa.array(gt, pa.list_(pa.float32()))
    )
    pq.write_table(t, shard)
    found = problems(validate(dataset))
    assert any(
        "column 'traj_gt' has type list<element: float>, expected fixed_size_list" in p
        for p in found
    ), found
    assert any("'traj_gt' has a length other than 32 in 1 row(s) (rows 1)" in p for p in found)


def test_a_file_without_our_metadata_or_version(dataset: Path) -> None:
    shard = dataset / "test" / "part-00000.parquet"
    t = pq.read_table(shard)
    pq.write_table(t.replace_schema_metadata(None), shard)
    found = problems(validate(dataset))
    assert any(
        "no schema_version in the Parquet metadata" in p and "'drift-data shard --force'" in p
        for p in found
    ), found
    md = {b"schema_version": b"2.1", b"table": b"samples"}
    pq.write_table(t.replace_schema_metadata(md), shard)
    result = validate(dataset)
    assert result.exit_code == 8
    assert any(
        "samples schema version 2.1 is incompatible with 1.0" in p
        and "rebuild it with 'drift-data shard --force'" in p
        for p in problems(result)
    )


def test_meta_mismatches_and_split_leaks(dataset: Path) -> None:
    info = json.loads((dataset / "meta" / "info.json").read_text())
    info["counts"]["test"] = 31
    (dataset / "meta" / "info.json").write_text(json.dumps(info))

    def leak(rows: list[dict[str, Any]]) -> None:
        rows[0]["anchor_x"] = 110.0  # a train anchor inside a test block
        rows[1]["anchor_x"] = 90.0  # its label runs into the test block at x >= 100

    edit_rows(dataset / "train" / "part-00000.parquet", leak)
    found = problems(validate(dataset))
    joined = "\n".join(found)
    assert "meta/info.json: counts.test is 31, the shards hold 30 rows" in joined
    assert "train anchors lie in test blocks (50 m) in 1 row(s) (rows 0) of train" in joined
    assert "train labels enter test blocks in 2 row(s) (rows 0, 1) of train" in joined
    (dataset / "meta" / "stats.json").unlink()
    assert any("stats.json: missing" in p for p in problems(validate(dataset)))


def test_split_check_is_a_note_without_anchor_columns(dataset: Path) -> None:
    for split in ("train", "test"):
        shard = dataset / split / "part-00000.parquet"
        t = pq.read_table(shard)
        pq.write_table(t.drop_columns(["anchor_x", "anchor_y", "anchor_yaw"]), shard)
    refresh_bytes(dataset)
    report = validate_dataset(dataset, adequacy=SMALL)
    assert report.ok, report.problems
    assert any("spatial split not checked" in n for n in report.notes)


def test_validate_missing_dataset(tmp_path: Path) -> None:
    result = validate(tmp_path / "none")
    assert result.exit_code == 3
    assert "dataset folder not found" in result.stderr
    with pytest.raises(InputNotFoundError, match="dataset folder not found"):
        validate_dataset(tmp_path / "none")


def test_challenge_split_is_validated_after_mining(dataset: Path, tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["filter-challenge", str(dataset), "--report", str(tmp_path / "r" / "challenge.json")]
    )
    assert result.exit_code == 0, result.output
    assert validate(dataset).exit_code == 0

    def stranger(rows: list[dict[str, Any]]) -> None:
        rows[0]["sample_id"] = "not-in-test"

    edit_rows(dataset / "challenge" / "part-00000.parquet", stranger)
    assert any(
        "challenge/: 1 sample_id(s) not in the test split" in p for p in problems(validate(dataset))
    )


def test_stats_json_counts_and_distributions(dataset: Path) -> None:
    result = runner.invoke(app, ["stats", str(dataset), "--json"])
    assert result.exit_code == 0, result.stderr
    stats = json.loads(result.stdout)
    test = stats["splits"]["test"]
    assert test["count"] == N_TEST
    assert test["per_bag"] == {"bag0000-a": 15, "bag0001-b": 15}
    t = pq.read_table(dataset / "test" / "part-00000.parquet")
    assert test["challenge"] == sum(t.column("challenge").to_pylist())
    width = np.asarray(t.column("width_m").to_numpy(), dtype=np.float64)
    assert test["distributions"]["width_m"]["mean"] == pytest.approx(width.mean())
    assert test["distributions"]["width_m"]["p50"] == pytest.approx(np.median(width))
    assert test["distributions"]["expert_jerk"]["missing"] == 4
    assert test["distributions"]["points_per_sample"]["mean"] == pytest.approx(
        30 + (N_TEST - 1) / 2
    )
    assert test["distributions"]["goal_local_dist_m"]["mean"] == pytest.approx(14.4, abs=1e-4)
    table = runner.invoke(app, ["stats", str(dataset)], env={"COLUMNS": "200"})
    assert table.exit_code == 0
    assert "bag0000-a" in table.stdout and "points_per_sample" in table.stdout


def test_show_without_png_writes_the_sample_id_here_and_refuses_a_folder(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--png is optional, as in `drift plan`; a folder there is a usage error, not a bug."""
    sid = "bag0000-a-test-00000"
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["show", str(dataset), sid])
    assert result.exit_code == 0, result.stderr
    assert (tmp_path / f"{sid}.png").read_bytes().startswith(b"\x89PNG")
    folder = tmp_path / "pngs"
    folder.mkdir()
    result = runner.invoke(app, ["show", str(dataset), sid, "--png", str(folder)])
    assert result.exit_code == ExitCode.USAGE
    assert result.stderr.strip().splitlines() == [
        f"error: {folder}: is a folder; pass the path of the file to write (it may lie inside it)"
    ]
    assert list(folder.iterdir()) == []


def test_show_writes_a_png(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "view" / "sample.png"
    sid = "bag0000-a-test-00000"
    result = runner.invoke(app, ["show", str(dataset), sid, "--png", str(out)])
    assert result.exit_code == 0, result.stderr
    data = out.read_bytes()
    assert data.startswith(b"\x89PNG") and len(data) > 10_000
    result = runner.invoke(app, ["show", str(dataset), "nope", "--png", str(out)])
    assert result.exit_code == 6
    assert "no sample 'nope' in any split" in result.stderr
    # the error's advice works: it lists the ids, and one of them draws
    assert f"list them with 'drift-data stats {dataset} --ids [--split test]'" in result.stderr
    listed = runner.invoke(app, ["stats", str(dataset), "--ids", "--split", "test"])
    assert listed.exit_code == 0, listed.stderr
    test_ids = listed.stdout.split()
    shard = pq.read_table(dataset / "test" / "part-00000.parquet", columns=["sample_id"])
    assert test_ids == shard.column(0).to_pylist() and len(test_ids) == N_TEST
    assert sid in test_ids
    every = runner.invoke(app, ["stats", str(dataset), "--ids"]).stdout.split()
    assert len(every) > len(test_ids) and set(test_ids) <= set(every)
    # --split without --ids is a usage error; a split with no shards says which exist
    result = runner.invoke(app, ["stats", str(dataset), "--split", "test"])
    assert result.exit_code == 2 and "--split goes with --ids" in result.stderr


def test_show_title_carries_the_flags(dataset: Path) -> None:
    from pipeline.mining.metrics import ChallengeThresholds
    from pipeline.tools.show import _flag_text, find_sample

    split, row = find_sample(dataset, "bag0000-a-test-00006")
    assert split == "test"
    text = _flag_text(row, ChallengeThresholds())
    assert "width_m=3.00 (<2: ok)" in text
    assert "clutter=0.30 (>0.15: FLAG)" in text
    assert "expert_jerk=n/a" in text


def _drop_anchor_columns(dataset: Path) -> dict[str, list[float]]:
    poses = {}
    for split in ("train", "test"):
        shard = dataset / split / "part-00000.parquet"
        t = pq.read_table(shard)
        for sid, x, y, yaw in zip(
            t.column("sample_id").to_pylist(),
            t.column("anchor_x").to_pylist(),
            t.column("anchor_y").to_pylist(),
            t.column("anchor_yaw").to_pylist(),
            strict=True,
        ):
            poses[sid] = [x, y, yaw]
        pq.write_table(t.drop_columns(["anchor_x", "anchor_y", "anchor_yaw"]), shard)
    return poses


def _write_labels(root: Path, poses: dict[str, list[float]]) -> None:
    from schemas import schema_metadata, spec

    for bag in ("bag0000-a", "bag0001-b"):
        rows = [
            {"sample_id": s, "bag_id": bag, "stamp_ns": 0, "split": "x", "anchor_pose": p}
            for s, p in poses.items()
            if s.startswith(bag)
        ]
        table = pa.Table.from_pylist(rows, schema=spec("labels").schema)
        (root / bag).mkdir(parents=True)
        pq.write_table(
            table.replace_schema_metadata(schema_metadata("labels")), root / bag / "labels.parquet"
        )


def test_split_check_reads_anchor_poses_from_the_labels(dataset: Path, tmp_path: Path) -> None:
    poses = _drop_anchor_columns(dataset)
    labels = tmp_path / "labels"
    poses["bag0000-a-train-00000"] = [120.0, 5.0, 0.0]  # this train anchor sits in a test block
    del poses["bag0001-b-test-00003"]
    _write_labels(labels, poses)
    result = runner.invoke(
        app, ["validate", str(dataset), "--labels", str(labels), "--block-m", BLOCK_M, *SMALL_FLAGS]
    )
    assert result.exit_code == 8
    joined = "\n".join(problems(result))
    assert "train anchors lie in test blocks (50 m) in 1 row(s) (rows 0) of train" in joined
    assert f"test/part-00000.parquet: no label in {labels} for 1 row(s) (rows 3)" in joined
    result = runner.invoke(app, ["validate", str(dataset), "--labels", str(tmp_path / "void")])
    assert result.exit_code == 3
    assert "no */labels.parquet; pass the output folder of 'drift-data label'" in result.stderr


def test_split_by_bag(dataset: Path) -> None:
    result = runner.invoke(app, ["validate", str(dataset), "--split-by", "bag", *SMALL_FLAGS])
    assert result.exit_code == 8
    assert any(
        "the split is by bag, but bags ['bag0000-a', 'bag0001-b'] are in train and test" in p
        for p in problems(result)
    )


def test_challenge_rows_must_meet_the_recorded_rule(dataset: Path, tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "filter-challenge",
            str(dataset),
            "--mode",
            "all",
            "--report",
            str(tmp_path / "r" / "challenge.json"),
        ],
    )
    assert result.exit_code == 0, result.output

    def soften(rows: list[dict[str, Any]]) -> None:
        rows[0]["clutter"] = 0.01  # no longer meets every criterion

    edit_rows(dataset / "challenge" / "part-00000.parquet", soften)
    found = problems(validate(dataset))
    assert any(
        "challenge/: 1 row(s) (rows 0) do not meet the recorded rule (mode all" in p for p in found
    ), found


def _set(rows: list[dict[str, Any]], i: int, key: str, value: Any) -> None:
    rows[i][key] = value


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: _set(r, 1, "sample_id", r[0]["sample_id"]), "duplicate sample_id values"),
        (lambda r: _set(r, 2, "split", "train"), "'split' is not 'test' in 1 row(s) (rows 2)"),
        (lambda r: _set(r, 3, "expert_dt", None), "'traj_expert' and 'expert_dt' are not null"),
        (
            lambda r: _set(r, 4, "lidar_frame", [5] * len(r[4]["lidar_frame"])),
            "'lidar_frame' outside 0..2 in 1 row(s) (rows 4)",
        ),
        (
            lambda r: _set(r, 5, "expert_dt", list(reversed(r[5]["expert_dt"]))),
            "'expert_dt' is negative or decreasing in 1 row(s) (rows 5)",
        ),
        (
            lambda r: _set(r, 6, "traj_gt", [v * 1.2 for v in r[6]["traj_gt"]]),
            "'traj_gt' is longer than 15 m of arc in 1 row(s) (rows 6)",
        ),
        (lambda r: _set(r, 7, "bag_id", "bag9999-z"), "bag_ids lacks ['bag9999-z']"),
    ],
)
def test_row_problems_are_named(
    dataset: Path, edit: Callable[[list[dict[str, Any]]], None], message: str
) -> None:
    edit_rows(dataset / "test" / "part-00000.parquet", edit)
    found = problems(validate(dataset))
    assert any(message in p for p in found), found


def test_schema_problems_are_named(dataset: Path) -> None:
    shard = dataset / "test" / "part-00000.parquet"
    t = pq.read_table(shard)
    md = t.schema.metadata
    t = t.drop_columns(["clutter"]).append_column("extra", pa.array([1] * t.num_rows))
    pq.write_table(t.replace_schema_metadata(md), shard)
    found = problems(validate(dataset))
    assert any("test/part-00000.parquet: column 'clutter' is missing" in p for p in found), found
    assert any("unexpected columns ['extra']" in p for p in found), found
    shard.write_bytes(b"not parquet at all")
    found = problems(validate(dataset))
    assert any("test/part-00000.parquet: not a readable Parquet file" in p for p in found), found


def test_meta_file_problems_are_named(dataset: Path) -> None:
    stats_file = dataset / "meta" / "stats.json"
    stats = json.loads(stats_file.read_text())
    stats["goal_far"]["count"] = 3
    stats["traj_gt"]["mean"] = [0.0]
    del stats["clutter"]
    stats_file.write_text(json.dumps(stats))
    info_file = dataset / "meta" / "info.json"
    info = json.loads(info_file.read_text())
    info["schema_version"] = "3.0"
    info_file.write_text(json.dumps(info))
    found = "\n".join(problems(validate(dataset)))
    assert "meta/stats.json: goal_far.count is 3, the train shards give 24" in found
    assert "meta/stats.json: traj_gt.mean has 1 channel(s), the data has 2" in found
    assert "meta/stats.json: no entry for 'clutter'" in found
    assert (
        "schema_version 3.0 is incompatible with 1.0; rebuild with 'drift-data shard --force'"
        in found
    )
    info_file.write_text("{not json")
    assert any("meta/info.json: not valid JSON" in p for p in problems(validate(dataset)))


def test_library_errors(tmp_path: Path) -> None:
    from pipeline.errors import BagFormatError, MissingDataError
    from pipeline.tools import dataset as ds
    from pipeline.tools.stats import dataset_stats

    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingDataError, match="no shards in any of train, test, challenge"):
        dataset_stats(tmp_path / "empty")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(BagFormatError, match="expected a JSON object"):
        ds.read_json(tmp_path / "list.json")
    (tmp_path / "bad.parquet").write_bytes(b"PAR1 junk")
    with pytest.raises(BagFormatError, match=r"bad\.parquet: not a readable Parquet file"):
        ds.check_shard(tmp_path / "bad.parquet")


def test_filter_without_info_json(dataset: Path, tmp_path: Path) -> None:
    (dataset / "meta" / "info.json").unlink()
    args = ["filter-challenge", str(dataset), "--report", str(tmp_path / "r" / "challenge.json")]
    result = runner.invoke(app, args)
    assert result.exit_code == 3
    assert "info.json: missing" in result.stderr
    assert runner.invoke(app, [*args, "--no-update-info"]).exit_code == 0


def test_a_closed_pipe_is_not_an_internal_error(dataset: Path) -> None:
    """``drift-data stats DATASET --ids | head -1`` printed "internal error BrokenPipeError"."""
    import os
    import shutil
    import subprocess
    import sys

    exe = shutil.which("drift-data", path=os.path.dirname(sys.executable))
    assert exe is not None
    proc = subprocess.run(
        f"'{exe}' stats '{dataset}' --ids | head -1",
        shell=True, capture_output=True, text=True, check=False,
        env={"PATH": "/usr/bin:/bin", "DRIFT_NO_PROGRESS": "1"},
    )  # fmt: skip
    assert proc.stdout.count("\n") == 1
    assert "internal error" not in proc.stderr and "Traceback" not in proc.stderr
