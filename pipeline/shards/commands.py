"""``drift-data shard``: the labelled samples as a LeRobot-style shards directory."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cliutil import handle_errors, info
from pipeline.config import from_section, section
from pipeline.geometry.obstacles import Clearance
from pipeline.mining.metrics import ChallengeThresholds
from pipeline.shards.build import run_shard, summary
from pipeline.shards.config import ShardConfig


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
) -> None:
    """Sample rows (LiDAR of the last 3 scans, velocity, goals, A* and expert trajectories,
    challenge metrics) into OUT/{train,test}/part-*.parquet with OUT/meta/info.json and
    OUT/meta/stats.json; prints the counts as JSON on stdout.
    """
    cfg = from_section(ShardConfig, section("shard", params), max_shard_mb=max_shard_mb)
    thresholds = from_section(ChallengeThresholds, section("challenge", params))
    check = Clearance.from_metrics(section("metrics", params)) if cfg.check_labels else None
    result, skipped = run_shard(
        labels_root, extract, register, map_root, out, cfg, thresholds, check=check, force=force
    )
    if skipped:
        info(f"{out}: inputs unchanged, kept as is (use --force to rebuild)")
    typer.echo(summary(result, skipped))


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("shard")(handle_errors(shard_cmd))
