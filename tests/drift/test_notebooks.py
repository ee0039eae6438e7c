"""The notebooks run end to end on a tiny dataset and real (tiny, untrained) runs.

They are jupytext percent files; each is converted and executed with nbclient on the
venv's ``python3`` kernel, so a notebook that no longer matches the code fails here.
"""

from __future__ import annotations

from pathlib import Path

import jupytext
import nbclient
import pytest
import torch

from drift.data import load_stats
from drift.evaluate import EvalConfig, evaluate
from drift.metrics import MetricsConfig
from drift.models.registry import build_planner, save_checkpoint
from drift.report import ReportConfig, write_report

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
SMALL = {"ssp": {"hidden": 8, "layers": 1, "max_nodes": 32, "env_dim": 16}, "hidden": 16}


@pytest.fixture(scope="module")
def tiny_runs(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """runs/ with two evaluated checkpoints and the reports/ written from them."""
    root = tmp_path_factory.mktemp("nb")
    stats = load_stats(tiny_dataset)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for model in ("bc", "dtg"):
            torch.manual_seed(0)
            planner = build_planner(model, None, SMALL, stats)
            run = root / "runs" / model
            save_checkpoint(run, planner, {"model": model, "ablate": None}, stats)
            for split in ("test", "challenge"):
                evaluate(
                    run,
                    tiny_dataset,
                    split,
                    run / f"eval_{split}" / "metrics.json",
                    EvalConfig(steps=2, latency_runs=2, device="cpu", plot_samples=2),
                    MetricsConfig(),
                )
        cfg = ReportConfig(
            runs=str(root / "runs"),
            out=str(root / "reports"),
            dataset=str(tiny_dataset),
            grid_samples=2,
            grid_steps=2,
        )
        write_report(cfg)
    finally:
        torch.set_num_threads(threads)
    return root / "runs", root / "reports"


def test_notebooks_found() -> None:
    assert [p.name for p in NOTEBOOKS] == ["01_dataset_tour.py", "02_results.py"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(
    path: Path,
    tiny_dataset: Path,
    tiny_runs: tuple[Path, Path],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    runs, reports = tiny_runs
    monkeypatch.setenv("DRIFT_DATASET", str(tiny_dataset))
    monkeypatch.setenv("DRIFT_RUNS", str(runs))
    monkeypatch.setenv("DRIFT_REPORTS", str(reports))
    # the notebooks draw inline (their first cell says so); a headless Agg default set by
    # `make test` must not leak into the kernel
    monkeypatch.delenv("MPLBACKEND", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    nb = jupytext.read(path)
    client = nbclient.NotebookClient(
        nb, kernel_name="python3", timeout=120, resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 2  # every notebook draws its figures
