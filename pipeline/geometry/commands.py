"""``drift-data register``: refined poses per scan and a voxelized map per bag."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.cliutil import handle_errors, info
from pipeline.config import DEFAULT_PARAMS, from_section, section
from pipeline.errors import InputNotFoundError
from pipeline.io.extracted import extract_folders


@handle_errors
def register_cmd(
    extract_root: Path = typer.Argument(
        Path("extract"), help="An extract folder, or a folder of them."
    ),
    out: Path = typer.Option(Path("register"), "--out", help="Output root (one folder per bag)."),
    ground_truth: Path | None = typer.Option(
        None,
        "--ground-truth",
        help="Folder of <source stem>.truth.parquet files; adds ATE figures to the report.",
    ),
    no_icp: bool = typer.Option(False, "--no-icp", help="Odometry only (skip ICP refinement)."),
    summary: Path | None = typer.Option(
        None, "--summary", help="Where to write the summary JSON (default OUT/summary.json)."
    ),
    force: bool = typer.Option(False, "--force", help="Recompute even if inputs are unchanged."),
    params: Path = typer.Option(Path("params.yaml"), "--params", help="Parameters file."),
) -> None:
    """Pose per scan from odometry (+ ICP), map.pcd, report.json and summary.json."""
    from pipeline.geometry.register import RegisterConfig, check_usable, register_bag, write_summary

    # a missing default params.yaml means all defaults; a missing --params FILE is an error
    params_path = None if params == DEFAULT_PARAMS else params
    cfg = from_section(
        RegisterConfig, section("register", params_path), icp=False if no_icp else None
    )
    if ground_truth is not None and not ground_truth.is_dir():
        raise InputNotFoundError(
            f"{ground_truth}: no such ground-truth folder; pass --ground-truth DIR"
        )
    folders = extract_folders(extract_root)
    for folder in folders:  # refuse before anything is written
        check_usable(folder)
    reports: list[dict[str, Any]] = []
    for folder in folders:
        report, ran = register_bag(folder, out, cfg, ground_truth, force=force)
        reports.append(report)
        line = f"{folder.bag_id}: {'registered' if ran else 'unchanged, skipped'}"
        if ran:
            c = report["counts"]
            line += (
                f" ({report['scans']} scans: icp {c['icp']}, odom {c['odom']}, gap {c['gap']},"
                f" empty {c['empty']}; {report['scans_per_s']} scans/s)"
            )
        for name, a in report.get("ate", {}).items():
            line += f"; ATE xy {name} {a['xy_rmse_m']:.3f} m"
        info(line)
    write_summary(out, reports, summary)


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("register")(register_cmd)
