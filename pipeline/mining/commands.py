"""``drift-data filter-challenge``: mine the challenge subset out of a split's shards.

This is CLI glue above the layers: it joins the polars selection
(:mod:`pipeline.mining.subset`, which knows nothing of files) with the shards layout,
writer and info of :mod:`pipeline.shards`, which sit above mining.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa
import typer

from pipeline.atomic import atomic_dir, write_json, write_table
from pipeline.cliutil import fail, handle_errors, info, renamed_flag
from pipeline.config import from_section, section
from pipeline.mining.metrics import METRICS, ChallengeThresholds, Mode
from pipeline.mining.report import REPORT_JSON, write_report
from pipeline.mining.subset import subset_expr, summarize
from pipeline.shards.config import ShardConfig
from pipeline.shards.info import DatasetInfo
from pipeline.shards.layout import CHALLENGE, DEFAULT_MAX_SHARD_MB, INFO_PATH, shard_path
from pipeline.shards.writer import ShardWriter
from pipeline.tools import dataset as ds
from schemas import schema_metadata, spec

#: the report's place beside its input when --report is not given: DATASET/<this>
DEFAULT_REPORT = Path(CHALLENGE) / "report" / REPORT_JSON
_MB = 1024 * 1024


def _to_samples(df: pl.DataFrame) -> pa.Table:
    """A polars frame back to the exact samples schema (polars has no fixed-size lists)."""
    table = df.to_arrow()
    schema = spec(ds.SAMPLES).schema
    columns = [table.column(f.name).cast(f.type) for f in schema]
    return pa.Table.from_arrays(columns, schema=schema)


def _write_subset(root: Path, table: pa.Table, max_bytes: int) -> tuple[list[str], int]:
    """Replace ``root/challenge/`` with shards of ``table``; return their paths and bytes."""
    with atomic_dir(root / CHALLENGE) as tmp:
        # the writer names files "<split>/part-…" under its root: write into the temp
        # folder by giving its own name as the split
        writer = ShardWriter(tmp.parent, tmp.name, max_bytes)
        writer.add(table)
        writer.close()
        names = [Path(f).name for f in writer.files]
        if not names:
            # an empty subset still gets one empty shard, so readers see the schema
            names = [Path(shard_path(CHALLENGE, 0)).name]
            empty = spec(ds.SAMPLES).schema.empty_table()
            write_table(tmp / names[0], empty.replace_schema_metadata(schema_metadata(ds.SAMPLES)))
        size = sum((tmp / n).stat().st_size for n in names)
    return [f"{CHALLENGE}/{n}" for n in names], size


class SourceSplit(StrEnum):
    """The splits the challenge subset can be mined from."""

    TRAIN = "train"
    TEST = "test"


def filter_challenge(
    dataset: Path,
    th: ChallengeThresholds,
    report: Path,
    *,
    max_shard_mb: float = DEFAULT_MAX_SHARD_MB,
    update_info: bool = True,
) -> dict[str, Any]:
    """Select the challenge subset of ``th.split``, write its shards, report and counts.

    The subset's record (count, source split, mode, thresholds, shards) is written to
    ``challenge/info.json`` and, with ``update_info``, merged into ``meta/info.json``
    (counts, shards and bytes of the challenge split).

    Returns:
        The summary written to ``challenge.json``.
    """
    root = ds.require_dataset(dataset)
    info_file = root / INFO_PATH
    meta = DatasetInfo.load(info_file) if update_info else None
    files = ds.require_split(root, th.split)
    for f in files:
        ds.check_shard(f)
    lf = pl.scan_parquet([str(f) for f in files])
    summary = summarize(lf, th)
    subset = lf.filter(subset_expr(th)).with_columns(pl.lit(CHALLENGE).alias("split")).collect()
    values_df = lf.select([pl.col(m).cast(pl.Float64) for m in METRICS]).collect()
    values = {m: values_df[m].to_numpy() for m in METRICS}

    shards, size = _write_subset(root, _to_samples(subset), int(max_shard_mb * _MB))
    summary["shards"] = shards
    record = {
        "count": summary["subset_size"],
        "source_split": th.split,
        "mode": th.mode,
        "thresholds": summary["thresholds"],
        "shards": shards,
    }
    write_json(root / CHALLENGE / ds.SUBSET_RECORD, record)
    write_report(report, summary, values)

    if meta is not None:
        meta.counts[CHALLENGE] = summary["subset_size"]
        meta.shards[CHALLENGE] = shards
        meta.bytes[CHALLENGE] = size
        body = meta.to_dict()
        # DatasetInfo ignores unknown keys, so the record rides along for humans only
        body[CHALLENGE] = record
        write_json(info_file, body)
    return summary


@handle_errors
def filter_challenge_cmd(
    dataset: Path = typer.Argument(Path("dataset"), help="Dataset folder (meta/, train/, test/)."),
    split: SourceSplit | None = typer.Option(None, "--split", help="Split to mine (params: test)."),
    mode: Mode | None = typer.Option(None, "--mode", help="Combine criteria (params: any)."),
    width_m: float | None = typer.Option(None, "--width-m", help="Flag width below (m)."),
    clutter: float | None = typer.Option(None, "--clutter", help="Flag clutter above."),
    expert_jerk: float | None = typer.Option(
        None, "--expert-jerk", help="Flag expert jerk above (m/s³)."
    ),
    length_ratio: float | None = typer.Option(
        None, "--length-ratio", help="Flag expert/A* length ratio above."
    ),
    report: Path | None = typer.Option(
        None,
        "--report",
        help=f"The JSON report, its markdown and histograms beside it (DATASET/{DEFAULT_REPORT}).",
    ),
    report_dir: Path | None = typer.Option(None, "--report-dir", hidden=True),
    update_info: bool = typer.Option(
        True,
        "--update-info/--no-update-info",
        help="Also record the subset in DATASET/meta/info.json (turn off in a DVC stage, "
        "where meta/ is the shard stage's output); challenge/info.json is always written.",
    ),
    params: Path | None = typer.Option(
        None, "--params", help="params.yaml (default: ./params.yaml)."
    ),
) -> None:
    """Write DATASET/challenge/: the samples of --split that meet the thresholds, and a report."""
    old = None if report_dir is None else report_dir / REPORT_JSON
    report = renamed_flag(report, old, "--report-dir DIR", "--report DIR/challenge.json")
    report = dataset / DEFAULT_REPORT if report is None else report
    th = from_section(
        ChallengeThresholds,
        section("challenge", params),
        split=split.value if split is not None else None,
        mode=mode.value if mode is not None else None,
        width_m=width_m,
        clutter=clutter,
        expert_jerk=expert_jerk,
        length_ratio=length_ratio,
    )
    if th.split == CHALLENGE:
        raise fail("--split challenge would mine the subset out of itself; use test or train", 2)
    shard_cfg = from_section(ShardConfig, section("shard", params))
    summary = filter_challenge(
        dataset, th, report, max_shard_mb=shard_cfg.max_shard_mb, update_info=update_info
    )
    per = ", ".join(f"{m} {c['count']}" for m, c in summary["criteria"].items())
    info(
        f"challenge: {summary['subset_size']} of {summary['split_size']} {th.split} samples "
        f"(mode {th.mode}; {per}); report in {report}"
    )


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("filter-challenge")(filter_challenge_cmd)


__all__ = ["filter_challenge", "register"]
