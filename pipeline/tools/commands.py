"""``drift-data validate``, ``stats`` and ``show``: the tools to trust a dataset."""

from __future__ import annotations

import json
import sys
from enum import StrEnum
from pathlib import Path  # typer resolves the annotations at runtime
from typing import TYPE_CHECKING

import typer

from pipeline.atomic import write_bytes
from pipeline.cliutil import err_console, handle_errors, info, warn
from pipeline.config import from_section, section
from pipeline.errors import UsageError, ValidationError
from pipeline.shards.layout import MIN_TEST_PLACES

if TYPE_CHECKING:
    from drift.metrics import MetricsConfig

DATASET_ARG = typer.Argument(..., help="Dataset folder (meta/, train/, test/, challenge/).")
PARAMS_OPT = typer.Option(None, "--params", help="params.yaml (default: ./params.yaml).")


class DatasetSplit(StrEnum):
    """A dataset's splits, for ``--split``."""

    TRAIN = "train"
    TEST = "test"
    CHALLENGE = "challenge"


@handle_errors
def validate_cmd(
    dataset: Path = DATASET_ARG,
    labels: Path | None = typer.Option(
        None,
        "--labels",
        help="labels/ root: anchor poses for the split check when the shards lack them.",
    ),
    block_m: float | None = typer.Option(
        None, "--block-m", help="Split block size in m (default: info.json, params split, 50)."
    ),
    split_by: str | None = typer.Option(
        None, "--split-by", help="block or bag (default: info.json, params split)."
    ),
    min_test_places: int = typer.Option(
        MIN_TEST_PLACES,
        "--min-test-places",
        min=0,
        help="Fewest distinct 1 m anchor places the test split may hold (lower it only for a "
        "small test dataset).",
    ),
    params: Path | None = PARAMS_OPT,
) -> None:
    """Check schemas, shapes, values, waypoints, the split and meta files, and that the test
    split can compare planners (enough places, some samples whose straight line to the goal
    collides); exit 8 on problems.
    """
    from pipeline.mining.metrics import ChallengeThresholds
    from pipeline.tools.validate import AdequacySettings, SplitSettings, validate_dataset

    th = from_section(ChallengeThresholds, section("challenge", params))
    # flags beat info.json, which beats the params' split section
    split_params = section("split", params)
    settings = SplitSettings(
        by=split_by,
        block_m=block_m,
        labels=labels,
        fallback={k: split_params[k] for k in ("by", "block_m") if k in split_params},
    )
    bar = AdequacySettings(min_test_places=min_test_places, metrics=_metrics(params))
    report = validate_dataset(dataset, th, settings, bar)
    for note in report.notes:
        warn(note)
    if not report.ok:
        # one line per problem, then the summary line from the error handler
        for problem in report.problems:
            sys.stderr.write(f"problem: {problem}\n")
        raise ValidationError(
            f"{dataset}: {len(report.problems)} problem(s) found; fix the files listed "
            "or rebuild the dataset with 'drift-data shard --force'"
        )
    rows = ", ".join(f"{k} {v}" for k, v in report.rows.items())
    info(f"{dataset}: valid ({rows} rows)")


def _metrics(params: Path | None) -> MetricsConfig:
    from drift.metrics import MetricsConfig

    return from_section(MetricsConfig, section("metrics", params))


@handle_errors
def stats_cmd(
    dataset: Path = DATASET_ARG,
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout instead of tables."),
    labels: Path | None = typer.Option(
        None,
        "--labels",
        help="labels/ root: anchor poses and A* lengths for places, goals and path lengths "
        "(default: the shards' anchor columns, else meta/stats.json).",
    ),
    ids: bool = typer.Option(
        False, "--ids", help="Print the sample ids instead (one per line; see --split)."
    ),
    split: DatasetSplit | None = typer.Option(
        None, "--split", help="With --ids: only this split's ids (default: every split)."
    ),
    params: Path | None = PARAMS_OPT,
) -> None:
    """Counts per split and bag, distributions of metrics, goal distances and points, and
    whether each split can compare planners (places, bags, goal bearing, path length, the
    straight line's collision rate, the ground truth scored as a prediction).
    """
    from pipeline.tools.show import sample_ids
    from pipeline.tools.stats import dataset_stats, print_stats

    if ids:
        for sid in sample_ids(dataset, split.value if split is not None else None):
            typer.echo(sid)
        return
    if split is not None:
        raise UsageError("--split goes with --ids (the statistics cover every split)")
    stats = dataset_stats(dataset, labels=labels, metrics=_metrics(params))
    if as_json:
        typer.echo(json.dumps(stats, indent=2, sort_keys=True))
        return
    from rich.console import Console

    print_stats(stats, Console())


@handle_errors
def show_cmd(
    dataset: Path = DATASET_ARG,
    sample_id: str = typer.Argument(..., help="The sample_id to draw."),
    png: Path | None = typer.Option(
        None, "--png", help="Output PNG path (default: SAMPLE_ID.png here, ':' as '_')."
    ),
    params: Path | None = PARAMS_OPT,
) -> None:
    """Bird's-eye PNG of one sample: 3 LiDAR frames, GT and expert paths, goals, challenge flags."""
    from pipeline.mining.metrics import ChallengeThresholds
    from pipeline.tools.show import find_sample, render_sample

    th = from_section(ChallengeThresholds, section("challenge", params))
    split, row = find_sample(dataset, sample_id)
    if png is None:
        png = Path(f"{sample_id.replace(':', '_').replace('/', '_')}.png")
    write_bytes(png, render_sample(split, row, th))
    err_console.print(f"wrote {png} ({split})")


@handle_errors
def inspect_cmd(
    bag: Path = typer.Argument(..., help="ROS1 .bag, ROS2 bag folder or standalone .mcap."),
    msg_dir: Path | None = typer.Option(
        None, "--msg-dir", help="Folder of .msg files for ROS2 bags without type definitions."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Topics (types, counts, rates), the TF tree, the LiDAR's point layout or packets, the
    LiDAR and motion source extract would pick and why, and what later stages would lack
    (with the flag that fixes it). Exit codes as extract's."""
    from pipeline.errors import InputNotFoundError
    from pipeline.tools.inspect_bag import inspect_bag, render

    if not bag.exists():
        raise InputNotFoundError(f"{bag}: no such file or folder; check the path of the bag")
    ins = inspect_bag(bag, msg_dir)
    typer.echo(json.dumps(ins.as_dict(), indent=2) if as_json else render(ins))


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("validate")(validate_cmd)
    app.command("inspect")(inspect_cmd)
    app.command("stats")(stats_cmd)
    app.command("show")(show_cmd)
