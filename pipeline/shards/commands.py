"""``drift-data shard``: the labelled samples as a LeRobot-style shards directory."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, warn
from pipeline.config import from_section, section
from pipeline.executor import executor_config
from pipeline.geometry.obstacles import Clearance
from pipeline.mining.metrics import ChallengeThresholds
from pipeline.shards.build import run_shard, summary
from pipeline.shards.config import ShardConfig
from pipeline.shards.layout import TEST, TRAIN

if TYPE_CHECKING:
    from pipeline.shards.info import DatasetInfo

#: what to change when a split comes out empty (the split is made by 'drift-data label')
EMPTY_SPLIT_FIX = {
    TEST: (
        "raise split.test_fraction or lower split.block_m in params.yaml (with split.by: bag, "
        "list a bag in split.test_bags), or drive longer or more routes"
    ),
    TRAIN: "lower split.test_fraction or keep split.ensure_both: true in params.yaml",
}


def empty_split_warnings(out: Path, result: DatasetInfo) -> list[str]:
    """One line per empty train/test split of ``result``, naming the setting to change."""
    lines = []
    for split in (TRAIN, TEST):
        if result.counts.get(split, 0) == 0:
            dropped = result.labels_dropped.get(split, 0)
            why = f" ({dropped} label(s) left out by shard.check_labels)" if dropped else ""
            lines.append(
                f"{out}: the {split} split is empty{why}; {EMPTY_SPLIT_FIX[split]}, then re-run "
                "'drift-data label' and 'drift-data shard'"
            )
    return lines


def shard_cmd(
    labels_root: Path = typer.Argument(
        Path("labels"), help="labels/ root (from 'drift-data label')."
    ),
    extract: Path = typer.Option(Path("extract"), "--extract", help="extract/ root."),
    register: Path = typer.Option(Path("register"), "--register", help="register/ root."),
    map_root: Path = typer.Option(Path("map"), "--map", help="map/ root."),
    out: Path = typer.Option(Path("dataset"), "--out", help="The shards directory to write."),
    force: bool = typer.Option(False, "--force", help="Rebuild even if the inputs are unchanged."),
    params: Path | None = typer.Option(
        None,
        "--params",
        help="params.yaml (sections shard, challenge, metrics) (default: params.yaml).",
    ),
    max_shard_mb: float | None = typer.Option(
        None, "--max-shard-mb", help="Override shard.max_shard_mb."
    ),
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
) -> None:
    """Sample rows (LiDAR of the last 3 scans, velocity, goals, A* and expert trajectories,
    challenge metrics) into OUT/{train,test}/part-*.parquet with OUT/meta/info.json and
    OUT/meta/stats.json (with the per-split adequacy figures under "_adequacy"); prints
    the counts as JSON on stdout and warns when a split is empty.
    """
    cfg = from_section(ShardConfig, section("shard", params), max_shard_mb=max_shard_mb)
    thresholds = from_section(ChallengeThresholds, section("challenge", params))
    from drift.metrics import MetricsConfig

    metrics_section = section("metrics", params)
    check = Clearance.from_metrics(metrics_section) if cfg.check_labels else None
    metrics = from_section(MetricsConfig, metrics_section)
    result, skipped = run_shard(
        labels_root,
        extract,
        register,
        map_root,
        out,
        cfg,
        thresholds,
        check=check,
        metrics=metrics,
        force=force,
        executor=executor_config(params, executor, address),
    )
    if skipped:
        info(f"{out}: inputs unchanged, kept as is (use --force to rebuild)")
    for line in empty_split_warnings(out, result):
        warn(line)
    typer.echo(summary(result, skipped))


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("shard")(handle_errors(shard_cmd))
