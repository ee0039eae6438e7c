"""``drift-data register``: refined poses per scan and a voxelized map per bag."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, renamed_flag
from pipeline.config import DEFAULT_PARAMS, from_section, section
from pipeline.errors import InputNotFoundError
from pipeline.executor import Task, available_cpus, executor_config, run_tasks
from pipeline.io.extracted import extract_folders

# what one bag's registration declares to Ray (peak RSS 0.6 GB on a 480 s default bag)
REGISTER_MEMORY_GB = 1.5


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
    odometry: str | None = typer.Option(
        None,
        "--odometry",
        help="wheel: each scan's guess from the log's odometry/TF; lidar: from KISS-ICP on "
        "the scans, for logs without odometry (written as lidar_odom.parquet for map and "
        "label). Default: the robot profile's odometry, else wheel.",
    ),
    report: Path | None = typer.Option(
        None, "--report", help="Where to write the run's JSON report (default OUT/summary.json)."
    ),
    summary: Path | None = typer.Option(None, "--summary", hidden=True),
    force: bool = typer.Option(False, "--force", help="Recompute even if inputs are unchanged."),
    params: Path = typer.Option(Path("params.yaml"), "--params", help="Parameters file."),
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
) -> None:
    """Pose per scan from odometry (+ ICP), map.pcd, report.json and summary.json."""
    from pipeline.geometry.register import RegisterConfig, check_usable, register_bag, write_summary

    summary = renamed_flag(report, summary, "--summary", "--report")

    # a missing default params.yaml means all defaults; a missing --params FILE is an error
    params_path = None if params == DEFAULT_PARAMS else params
    cfg = from_section(
        RegisterConfig, section("register", params_path), icp=False if no_icp else None
    )
    if odometry is None:
        odometry = str(section("robot", params_path).get("odometry", "wheel"))
    if ground_truth is not None and not ground_truth.is_dir():
        raise InputNotFoundError(
            f"{ground_truth}: no such ground-truth folder; pass --ground-truth DIR"
        )
    folders = extract_folders(extract_root)
    for folder in folders:  # refuse before anything is written
        check_usable(folder, odometry)
    ex = executor_config(params_path, executor, address)
    # local: one bag at a time, its ICP matches take this process's CPUs; a Ray task keeps
    # to the one CPU it declares. The poses are the same bytes either way.
    threads = available_cpus() if ex.backend == "local" else 1
    tasks = [
        Task(folder.bag_id, register_bag, (folder, out, cfg, ground_truth),
             {"force": force, "odometry": odometry, "threads": threads}, cpus=1,
             memory_gb=REGISTER_MEMORY_GB)
        for folder in folders
    ]  # fmt: skip

    def done(task: Task, result: tuple[dict[str, Any], bool]) -> None:
        report, ran = result
        line = f"{task.key}: {'registered' if ran else 'unchanged, skipped'}"
        if ran:
            c = report["counts"]
            line += (
                f" ({report['scans']} scans: icp {c['icp']}, odom {c['odom']}, gap {c['gap']},"
                f" empty {c['empty']}; {report['scans_per_s']} scans/s)"
            )
        for name, a in report.get("ate", {}).items():
            line += f"; ATE xy {name} {a['xy_rmse_m']:.3f} m"
        info(line)

    results = run_tasks(tasks, ex, description="register", on_result=done)
    reports: list[dict[str, Any]] = [report for report, _ in results]
    write_summary(out, reports, summary)


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("register")(register_cmd)
