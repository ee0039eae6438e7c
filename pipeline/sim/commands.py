"""``drift-data simulate``: write the embedded default dataset (simulated Husky logs)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.atomic import write_json, write_text
from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, progress
from pipeline.config import from_section, load_params, section
from pipeline.executor import executor_config

DEFAULT_OUT = Path("data/sim")
#: what an unused simulation leaves in OUT (``--when-used``), and in OUT/truth
UNUSED_NOTE = "NO_SIMULATION.md"


def bags_read_from(patterns: Any, folder: Path) -> bool:
    """Whether any ``bags:`` pattern names a path inside ``folder`` (no ``bags:`` at all
    counts as yes: extract then has nothing else to read)."""
    if isinstance(patterns, str):
        patterns = [patterns]
    if not patterns:
        return True
    root = Path(folder).resolve()
    return any(Path(str(p)).resolve().is_relative_to(root) for p in patterns)


def _write_unused(out_dir: Path, patterns: Any, report: Path | None) -> None:
    """OUT with a note and an empty truth folder's note instead of a drive."""
    why = (
        f"No drive was simulated: params.yaml's `bags:` ({patterns}) reads no bag from "
        f"{out_dir}/ (drift-data simulate --when-used). The truth/ folder is empty, so "
        "registration and the map are not scored against a simulator's truth.\n"
    )
    write_text(out_dir / UNUSED_NOTE, why)
    write_text(out_dir / "truth" / UNUSED_NOTE, why)
    if report is not None:
        write_json(Path(report), {"simulated": False, "bags": patterns})


@handle_errors
def simulate_cmd(
    out: Path | None = typer.Option(
        None, "--out", help="Output folder (default: params or data/sim)."
    ),
    seed: int | None = typer.Option(None, "--seed", help="World and noise seed."),
    worlds: int | None = typer.Option(None, "--worlds", help="How many worlds (one drive each)."),
    duration_s: float | None = typer.Option(
        None, "--duration-s", help="Seconds of driving per world."
    ),
    formats: str | None = typer.Option(
        None, "--formats", help="Comma-separated subset of bag,ros2_sqlite3,ros2_mcap,mcap."
    ),
    params: Path | None = typer.Option(
        None, "--params", help="params.yaml to read (section 'simulate')."
    ),
    force: bool = typer.Option(
        False, "--force", help="Regenerate even if the outputs are up to date."
    ),
    report: Path | None = typer.Option(
        None, "--report", help="JSON file for the run's timings (kept out of the bag folder)."
    ),
    when_used: bool = typer.Option(
        False,
        "--when-used",
        help="Simulate only if params.yaml's bags: reads from OUT; otherwise write OUT with "
        "a note and an empty truth/ folder (the DAG on your own bags).",
    ),
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
) -> None:
    """Simulate a Husky with a VLP-16 driving procedural outdoor worlds; write the bags.

    Prints the written bag paths on stdout, one per line.
    """
    from pipeline.sim.api import SimConfig, simulate

    sec = section("simulate", params)
    out_dir = out if out is not None else Path(sec.get("out", DEFAULT_OUT))
    if when_used:
        patterns = load_params(params).get("bags")
        if not bags_read_from(patterns, out_dir):
            _write_unused(out_dir, patterns, report)
            info(f"simulate: bags: {patterns} reads nothing from {out_dir}; no drive simulated")
            return
    for note in (out_dir / UNUSED_NOTE, out_dir / "truth" / UNUSED_NOTE):
        note.unlink(missing_ok=True)  # a note of an earlier unused run
    cfg = from_section(
        SimConfig,
        {k: v for k, v in sec.items() if k != "out"},
        seed=seed,
        worlds=worlds,
        duration_s=duration_s,
        formats=formats,
    )
    with progress() as bar:
        tasks = [bar.add_task(f"simulate world {i}", total=1.0) for i in range(cfg.worlds)]

        def on_progress(world: int, fraction: float) -> None:
            bar.update(tasks[world], completed=fraction)

        ex = executor_config(params, executor, address)
        if ex.backend != "local":
            bar.stop()  # the executor shows progress across worlds
        paths = simulate(
            cfg, out_dir, force=force, on_progress=on_progress, executor=ex, report=report
        )
    info(f"{len(paths)} bag(s) in {out_dir}")
    for p in paths:
        typer.echo(str(p))


def register(app: typer.Typer) -> None:
    """Add this layer's commands to ``app``."""
    app.command("simulate")(simulate_cmd)
