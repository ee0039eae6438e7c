"""``drift-data label``: A* expert labels and the train/test split for every extracted bag."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import typer

from pipeline.atomic import params_hash, write_json
from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, progress
from pipeline.config import from_section, section
from pipeline.executor import ExecutorConfig, Task, available_cpus, executor_config, run_tasks
from pipeline.io.extracted import extract_folders
from pipeline.labelling.clouds import CloudSpec
from pipeline.labelling.config import LabelConfig, SplitConfig
from pipeline.labelling.labeller import LABELS, existing_hash, inputs_hash, label_bag
from pipeline.labelling.split import TEST, TRAIN, bag_test_set

REPORT = "report.json"
# what one bag's labelling declares to Ray
LABEL_MEMORY_GB = 2.0


def run_label(
    extract_root: Path,
    register_root: Path,
    map_root: Path,
    out: Path,
    cfg: LabelConfig,
    split_cfg: SplitConfig,
    *,
    force: bool = False,
    report_path: Path | None = None,
    clouds: CloudSpec | None = None,
    executor: ExecutorConfig | None = None,
) -> dict[str, Any]:
    """Label every bag under ``extract_root``; write ``out/<bag_id>/`` and the report.

    The report goes to ``report_path`` (default ``out/report.json``).

    Returns:
        The report (also written to ``out/report.json``).
    """
    folders = extract_folders(extract_root)
    params: dict[str, Any] = {
        "label": dataclasses.asdict(cfg),
        "split": dataclasses.asdict(split_cfg),
    }
    if clouds is not None:
        params["clouds"] = dataclasses.asdict(clouds)
    test_bags = (
        bag_test_set([f.bag_id for f in folders], split_cfg) if split_cfg.by == "bag" else None
    )
    previous: dict[str, Any] = {}
    report_path = report_path if report_path is not None else out / REPORT
    if report_path.is_file():
        try:
            previous = json.loads(report_path.read_text()).get("bags", {})
        except (json.JSONDecodeError, AttributeError):
            previous = {}
    bags: dict[str, Any] = {}
    tasks: list[Task] = []
    ex = executor if executor is not None else ExecutorConfig()
    # local: one bag at a time, so its searches take this process's CPUs; a Ray task
    # keeps to the one CPU it declares. The labels are the same bytes either way.
    threads = available_cpus() if ex.backend == "local" else 1
    for folder in folders:
        bag_is_test = None if test_bags is None else folder.bag_id in test_bags
        digest = inputs_hash(
            folder,
            register_root / folder.bag_id,
            map_root / folder.bag_id,
            {**params, "bag_is_test": bag_is_test},
        )
        target = out / folder.bag_id / LABELS
        if not force and existing_hash(target) == digest and folder.bag_id in previous:
            entry = dict(previous[folder.bag_id])
            entry["skipped_unchanged"] = True
            bags[folder.bag_id] = entry
            info(f"{folder.bag_id}: labels unchanged, skipped (use --force to redo)")
        else:
            bags[folder.bag_id] = None  # keeps the bags' order in the report
            args = (
                folder,
                register_root / folder.bag_id,
                map_root / folder.bag_id,
                out / folder.bag_id,
                cfg,
                split_cfg,
                bag_is_test,
                digest,
                clouds,
                threads,
            )
            tasks.append(Task(folder.bag_id, label_bag, args, memory_gb=LABEL_MEMORY_GB))
    if ex.backend == "local":
        with progress() as bar:
            task_id = bar.add_task("label", total=len(tasks))
            results = run_tasks(
                tasks, ex, description="label", on_result=lambda _t, _r: bar.advance(task_id)
            )
    else:
        results = run_tasks(tasks, ex, description="label")
    for t, result in zip(tasks, results, strict=True):
        bags[t.key] = result.report()
    totals = {s: sum(int(b["samples"].get(s, 0)) for b in bags.values()) for s in (TRAIN, TEST)}
    report = {
        "params_hash": params_hash(params),
        "split_by": split_cfg.by,
        "totals": totals,
        "bags": bags,
    }
    write_json(report_path, report)
    return report


def label_cmd(
    extract_root: Path = typer.Argument(Path("extract"), help="extract/ root (or one bag folder)."),
    register: Path = typer.Option(Path("register"), "--register", help="register/ root."),
    map_root: Path = typer.Option(Path("map"), "--map", help="map/ root."),
    out: Path = typer.Option(Path("labels"), "--out", help="Output root."),
    force: bool = typer.Option(False, "--force", help="Redo bags whose inputs are unchanged."),
    params: Path | None = typer.Option(
        None,
        "--params",
        help="params.yaml to read the label/split sections from, and shard.crop_radius_m,"
        " shard.voxel_m and the metrics obstacle band (default: params.yaml).",
    ),
    seed: int | None = typer.Option(None, "--seed", help="Override label.seed."),
    goals_per_anchor: int | None = typer.Option(
        None, "--goals-per-anchor", help="Override label.goals_per_anchor (samples per anchor)."
    ),
    lidar_hz: float | None = typer.Option(
        None, "--lidar-hz", help="Override label.lidar_hz (anchors per second of log)."
    ),
    split_by: str | None = typer.Option(None, "--split-by", help="block or bag."),
    report: Path | None = typer.Option(
        None, "--report", help="Where to write the report (default: OUT/report.json)."
    ),
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
) -> None:
    """A* labels (16 waypoints, 15 m) for anchors at lidar_hz, split spatially into train/test.

    Writes OUT/<bag_id>/labels.parquet and labels.png, and OUT/report.json; prints the
    report's totals as JSON on stdout.
    """
    cfg = from_section(
        LabelConfig,
        section("label", params),
        seed=seed,
        goals_per_anchor=goals_per_anchor,
        lidar_hz=lidar_hz,
    )
    split_cfg = from_section(SplitConfig, section("split", params), by=split_by)
    clouds = None
    if cfg.scan_obstacles:
        clouds = CloudSpec.from_params(params)
    result = run_label(
        extract_root,
        register,
        map_root,
        out,
        cfg,
        split_cfg,
        force=force,
        report_path=report,
        clouds=clouds,
        executor=executor_config(params, executor, address),
    )
    typer.echo(json.dumps({"out": str(out), **result["totals"]}))


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("label")(handle_errors(label_cmd))
