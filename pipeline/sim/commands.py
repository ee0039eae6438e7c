"""``drift-data simulate``: write the embedded default dataset (simulated Husky logs)."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, info, progress
from pipeline.config import from_section, section
from pipeline.executor import executor_config

DEFAULT_OUT = Path("data/sim")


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
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
) -> None:
    """Simulate a Husky with a VLP-16 driving procedural outdoor worlds; write the bags.

    Prints the written bag paths on stdout, one per line.
    """
    from pipeline.sim.api import SimConfig, simulate

    sec = section("simulate", params)
    out_dir = out if out is not None else Path(sec.get("out", DEFAULT_OUT))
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
