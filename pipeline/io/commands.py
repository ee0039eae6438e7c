"""``drift-data extract``: bags -> ``OUT/<bag_id>/`` tables (see :mod:`pipeline.io.extract`)."""

from __future__ import annotations

import glob
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, progress, warn
from pipeline.config import DEFAULT_PARAMS, from_section, load_params
from pipeline.errors import InputNotFoundError
from pipeline.executor import Task, executor_config, run_tasks
from pipeline.io.extract import ExtractConfig, ExtractResult, extract_bag

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

DEFAULT_OUT = Path("extract")
# what one bag's extraction declares to Ray (it streams in row groups)
EXTRACT_MEMORY_GB = 1.0


def resolve_bags(bags: list[Path], params: dict[str, object], params_path: Path) -> list[Path]:
    """The bags named on the command line, else the ``bags:`` globs of params.yaml.

    Raises:
        InputNotFoundError: Neither gives a bag.
    """
    if bags:
        return list(bags)
    patterns = params.get("bags") or []
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list):
        raise InputNotFoundError(f"{params_path}: 'bags:' must be a list of paths or globs")
    found: list[Path] = []
    for pattern in patterns:
        # a glob of params.yaml may be absolute or relative to the working directory
        matches = sorted(glob.glob(str(pattern)))  # noqa: PTH207
        found += [Path(m) for m in matches]
    if not found:
        raise InputNotFoundError(
            f"{params_path}: no bag matches 'bags: {patterns}'; pass BAG arguments, fix the "
            "globs, or run 'drift-data simulate' first"
        )
    return found


@handle_errors
def extract_cmd(
    bags: list[Path] = typer.Argument(
        None, help="ROS1 .bag, ROS2 bag folder or .mcap; default: the 'bags:' list of params.yaml."
    ),
    out: Path = typer.Option(DEFAULT_OUT, "--out", help="Folder that receives OUT/<bag_id>/."),
    lidar_topic: str | None = typer.Option(None, "--lidar-topic", help="PointCloud2 topic."),
    odom_topic: str | None = typer.Option(None, "--odom-topic", help="Odometry or TF topic."),
    msg_dir: Path | None = typer.Option(
        None, "--msg-dir", help="Folder of .msg files for ROS2 bags without type definitions."
    ),
    lidar_model: str | None = typer.Option(
        None,
        "--lidar-model",
        help="Velodyne model of a packet bag (VLP16, VLP32C, HDL32E, VLS128, ...); "
        "default: read from the packets.",
    ),
    calibration: Path | None = typer.Option(
        None,
        "--calibration",
        help="Velodyne calibration YAML of a packet bag; default: velodyne-decoder's "
        "bundled one for the model.",
    ),
    sensor_metadata: Path | None = typer.Option(
        None,
        "--sensor-metadata",
        help="Ouster sensor metadata JSON of a packet bag; default: the bag's metadata topic.",
    ),
    force: bool = typer.Option(False, "--force", help="Redo even if the output is up to date."),
    params: Path = typer.Option(DEFAULT_PARAMS, "--params", help="params.yaml to read."),
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
) -> None:
    """Extract LiDAR scans, odometry and static TF of each bag into Parquet tables.

    Prints one output folder per bag on stdout. Exit codes: 3 missing path, 4 not a
    bag / zero-byte / truncated / unknown serialization, 5 missing type definitions
    (use --msg-dir), 6 empty bag, or no PointCloud2 and no Velodyne packet topic.
    Velodyne VelodyneScan packets are decoded with velodyne-decoder, Ouster lidar packets
    with ouster-sdk (metadata from the bag or --sensor-metadata).
    """
    all_params = load_params(params if params != DEFAULT_PARAMS or params.exists() else None)
    section = all_params.get("extract")
    cfg = from_section(
        ExtractConfig,
        section if isinstance(section, dict) else None,
        lidar_topic=lidar_topic,
        odom_topic=odom_topic,
        msg_dir=str(msg_dir) if msg_dir is not None else None,
    )
    found = resolve_bags(bags or [], all_params, params)
    ex = executor_config(
        params if params != DEFAULT_PARAMS or params.exists() else None, executor, address
    )
    # the packet options: a flag, else the robot profile's field (robots/<name>.yaml)
    robot = all_params.get("robot") or {}
    calibration = calibration or _path_or_none(robot.get("calibration"))
    sensor_metadata = sensor_metadata or _path_or_none(robot.get("sensor_metadata"))
    options = {
        "force": force,
        "lidar_model": lidar_model or robot.get("lidar_model"),
        "calibration": calibration,
        "sensor_metadata": sensor_metadata,
    }
    tasks = [
        Task(str(bag), extract_bag, (bag, out, cfg), options, memory_gb=EXTRACT_MEMORY_GB)
        for bag in found
    ]
    if ex.backend == "local":
        for t in tasks:  # one progress bar per bag, message by message
            with progress() as bar:
                task = bar.add_task(f"extract {Path(t.key).name}", total=None)

                def step(done: int, total: int, bar: Progress = bar, task: TaskID = task) -> None:
                    bar.update(task, completed=done, total=total)

                _report(t.key, extract_bag(*t.args, **t.kwargs, on_progress=step))
    else:
        run_tasks(tasks, ex, description="extract", on_result=lambda t, r: _report(t.key, r))


def _path_or_none(value: object) -> Path | None:
    return Path(str(value)) if value else None


def _report(bag: str, result: ExtractResult) -> None:
    """The bag's lines on stderr, and its output folder on stdout."""
    if result.skipped:
        info(f"{bag}: up to date ({result.out_dir}); --force redoes it")
    else:
        for w in result.manifest.get("warnings", []):
            warn(f"{bag}: {w}")
        n = result.manifest["extracted"]
        info(f"{bag}: {n['scans']} scans, {n['odom']} odom rows -> {result.out_dir}")
    typer.echo(str(result.out_dir))


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("extract")(extract_cmd)
