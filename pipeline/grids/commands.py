"""``drift-data map``: occupancy grid, cost grid and map_server exports per bag."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, renamed_flag
from pipeline.config import DEFAULT_PARAMS, from_section, section
from pipeline.errors import InputNotFoundError
from pipeline.executor import Task, executor_config, run_tasks
from pipeline.io.extracted import extract_folders

# what one bag's map declares to Ray
MAP_MEMORY_GB = 1.5


@handle_errors
def map_cmd(
    register_root: Path = typer.Argument(
        Path("register"), help="The output root of 'drift-data register'."
    ),
    extract: Path = typer.Option(
        Path("extract"), "--extract", help="The extract root (scans are read from there)."
    ),
    out: Path = typer.Option(Path("map"), "--out", help="Output root (one folder per bag)."),
    ground_truth: Path | None = typer.Option(
        None,
        "--ground-truth",
        help="Folder of <source stem>.occupancy.npz true layouts; adds precision/recall.",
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
    """Occupancy (npz, map_server pgm+yaml, png), report.json and summary.json."""
    from pipeline.grids.mapping import MapConfig, build_map, check_inputs, write_summary

    summary = renamed_flag(report, summary, "--summary", "--report")

    # a missing default params.yaml means all defaults; a missing --params FILE is an error
    cfg = from_section(MapConfig, section("map", None if params == DEFAULT_PARAMS else params))
    if ground_truth is not None and not ground_truth.is_dir():
        raise InputNotFoundError(
            f"{ground_truth}: no such ground-truth folder; pass --ground-truth DIR"
        )
    folders = extract_folders(extract)
    for folder in folders:  # refuse (motion, points, registration) before anything is written
        check_inputs(folder, register_root)
    tasks = [
        Task(folder.bag_id, build_map, (folder, register_root, out, cfg, ground_truth),
             {"force": force}, cpus=1, memory_gb=MAP_MEMORY_GB)
        for folder in folders
    ]  # fmt: skip

    def done(task: Task, result: tuple[dict[str, Any], bool]) -> None:
        report, ran = result
        c = report["cells"]
        line = f"{task.key}: {'mapped' if ran else 'unchanged, skipped'}"
        line += f" (free {c['free']}, occupied {c['occupied']}, unknown {c['unknown']} cells)"
        if "vs_truth" in report:
            vt = report["vs_truth"]
            line += f"; precision {vt['precision']:.3f}, recall {vt['recall']:.3f}"
        info(line)

    params_path = None if params == DEFAULT_PARAMS else params
    results = run_tasks(
        tasks, executor_config(params_path, executor, address), description="map", on_result=done
    )
    reports: list[dict[str, Any]] = [report for report, _ in results]
    write_summary(out, reports, summary)


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("map")(map_cmd)
