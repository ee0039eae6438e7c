"""``drift report`` on fabricated eval outputs: exact tables, plots, README block, errors."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from drift.cli import app
from drift.report import (
    README_END,
    README_START,
    ReportConfig,
    collect_runs,
    grid_indices,
    read_per_sample,
    render_markdown,
    success_curve,
    thresholds,
    update_readme,
    write_report,
)
from pipeline.errors import (
    BagFormatError,
    InputNotFoundError,
    MissingDataError,
    ValidationError,
)

if TYPE_CHECKING:
    from pathlib import Path

# The paper's Table I (ISR, PCR, LF, FDE, Jerk, latency), used as fabricated metrics.
PAPER: dict[tuple[str, str | None], tuple[float, ...]] = {
    ("bc", None): (0.52, 5.55, 90.61, 1.44, 118.37, 0.05),
    ("cvae", None): (96.80, 4.73, 99.72, 0.041, 527.87, 0.09),
    ("s2tnet", None): (2.35, 5.32, 99.73, 0.712, 163.19, 0.08),
    ("dtg", None): (45.35, 32.47, 99.20, 0.699, 22.49, 0.14),
    ("drift", None): (91.66, 5.17, 99.73, 0.041, 27.19, 0.27),
    ("drift", "gnn"): (87.45, 5.40, 99.71, 0.058, 22.17, 0.30),
    ("drift", "gtgru"): (92.03, 5.47, 99.70, 0.043, 27.84, 2.10),
    ("drift", "attention"): (64.04, 5.51, 99.82, 0.094, 24.05, 0.29),
}
FDE = np.array([0.05, 0.2, 0.6, 1.0], dtype=np.float32)
COLLIDED = np.array([False, True, False, False])

EXPECTED_TEST = """\
### Test split (n = 4 samples)

| Method | ISR (%) ↑ | PCR (%) ↓ | LF (%) →100 | FDE (m) ↓ | Jerk (m/s³, dt = 0.1 s) ↓ | Latency (s, cpu, 1 thread) ↓ | PCR line hits (%) ↓ | PCR line clear (%) ↓ | Sampler |
|---|---:|---:|---:|---:|---:|---:|---:|---:|---|
| BC | 0.52 | 5.55 | 90.61 | 1.440 | 118.37 | **0.050** | — | — | — |
| CVAE | **96.80** | **4.73** | 99.72 | **0.041** | 527.87 | 0.090 | — | — | — |
| S2TNet | 2.35 | 5.32 | 99.73 | 0.712 | 163.19 | 0.080 | — | — | — |
| DTG | 45.35 | 32.47 | 99.20 | 0.699 | 22.49 | 0.140 | — | — | ddim × 10 |
| DRIFT | 91.66 | 5.17 | 99.73 | **0.041** | 27.19 | 0.270 | — | — | ddim × 10 |
| DRIFT w/o GNN | 87.45 | 5.40 | 99.71 | 0.058 | **22.17** | 0.300 | — | — | ddim × 10 |
| DRIFT w/o GTGRU (U-Net) | 92.03 | 5.47 | 99.70 | 0.043 | 27.84 | 2.100 | — | — | ddim × 10 |
| DRIFT w/o attention | 64.04 | 5.51 | **99.82** | 0.094 | 24.05 | 0.290 | — | — | ddim × 10 |
"""  # noqa: E501


def _write_run(
    root: Path,
    name: str,
    model: str,
    ablate: str | None,
    split: str,
    values: tuple[float, ...],
    **extra: Any,
) -> Path:
    isr, pcr, lf, fde, jerk, lat = values
    diffusion = model in ("dtg", "drift")
    metrics = {
        "model": model,
        "ablate": ablate,
        "split": split,
        "n": 4,
        "FDE": fde,
        "LF": lf,
        "LF_abs_dev": abs(lf - 100.0),
        "Jerk": jerk,
        "jerk_dt": 0.1,
        "PCR": pcr,
        "ISR": isr,
        "latency_s": lat,
        "latency_device": "cpu",
        "latency_threads": 1,
        "sampler": "ddim" if diffusion else "none",
        "steps": 10 if diffusion else 1,
        **extra,
    }
    folder = root / name / f"eval_{split}"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metrics.json").write_text(json.dumps(metrics))
    table = pa.table(
        {
            "sample_id": ["a", "b", "c", "d"],
            "fde": pa.array(FDE),
            "collided": pa.array(COLLIDED),
            "success": pa.array((FDE < 0.5) & ~COLLIDED),
            "jerk": pa.array(np.ones(4, np.float32)),
            "lf": pa.array(np.full(4, 100.0, np.float32)),
        }
    )
    pq.write_table(table, folder / "per_sample.parquet")
    return folder


def _paper_runs(root: Path, splits: tuple[str, ...] = ("test", "challenge")) -> Path:
    # fabricated in reverse order: the report must sort rows into the paper's order
    for (model, ablate), values in reversed(PAPER.items()):
        name = model if ablate is None else f"{model}-{ablate}"
        for split in splits:
            _write_run(root, name, model, ablate, split, values)
    return root


def _cfg(tmp_path: Path, **kw: Any) -> ReportConfig:
    return ReportConfig(runs=str(tmp_path / "runs"), out=str(tmp_path / "reports"), **kw)


def test_table_matches_paper_numbers(tmp_path: Path) -> None:
    results = collect_runs(_paper_runs(tmp_path / "runs"))
    md = render_markdown(results)
    assert EXPECTED_TEST in md
    assert EXPECTED_TEST.replace("### Test split", "### Challenge split") in md
    assert md.index("### Test split") < md.index("### Challenge split")
    assert "Not evaluated" not in md


def test_missing_rows_listed_and_mixed_dt_printed_per_cell(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    _write_run(runs, "a", "drift", None, "test", PAPER[("drift", None)])
    _write_run(runs, "b", "bc", None, "test", PAPER[("bc", None)], jerk_dt=0.05)
    md = render_markdown(collect_runs(runs))
    assert "| BC | 0.52 | 5.55 | 90.61 | 1.440 | 118.37 (dt 0.05 s) |" in md
    assert "| DRIFT | **91.66** | **5.17** | **99.73** | **0.041** | **27.19** (dt 0.1 s) |" in md
    assert "Not evaluated on this split: CVAE, S2TNet, DTG, DRIFT w/o GNN" in md
    assert "### Challenge split\n\nNo evaluated run for this split." in md


def test_success_curve_equals_isr_at_half_metre() -> None:
    thr = np.array([0.1, 0.25, 0.5, 0.65, 1.05])
    curve = success_curve(FDE.astype(np.float64), COLLIDED, thr)
    np.testing.assert_allclose(curve, [25.0, 25.0, 25.0, 50.0, 75.0])
    isr = 100.0 * np.mean((FDE < 0.5) & ~COLLIDED)
    assert curve[2] == pytest.approx(isr)


def test_write_report_files(tmp_path: Path) -> None:
    _paper_runs(tmp_path / "runs")
    out = write_report(_cfg(tmp_path, fde_step_m=0.25, fde_max_m=1.0), grid=False)
    assert out.rows == 16
    md = (tmp_path / "reports" / "results.md").read_text()
    assert md.startswith("# Results (Table I)\n\n### Test split")
    data = json.loads((tmp_path / "reports" / "results.json").read_text())
    assert list(data["test"]) == [
        "bc",
        "cvae",
        "s2tnet",
        "dtg",
        "drift",
        "drift_wo_gnn",
        "drift_wo_gtgru",
        "drift_wo_attention",
    ]
    assert data["challenge"]["drift_wo_gnn"]["FDE"] == pytest.approx(0.058)
    assert data["test"]["drift"]["label"] == "DRIFT"
    # `dvc metrics show` reads one small file per (split, row): the headline figures only
    head = json.loads(
        (tmp_path / "reports" / "metrics" / "challenge" / "drift_wo_gnn.json").read_text()
    )
    assert set(head) == {"ISR", "PCR", "FDE", "Jerk"}  # the fabricated runs have no line split
    assert head["FDE"] == pytest.approx(0.058)
    assert len(list((tmp_path / "reports" / "metrics").glob("*/*.json"))) == 16
    plots = tmp_path / "reports" / "plots"
    csv = (plots / "success_vs_fde_test.csv").read_text().splitlines()
    assert csv[0].startswith("threshold_m,bc,cvae,s2tnet,dtg,drift,drift_wo_gnn")
    assert csv[1:] == [
        "0.25," + ",".join(["25.0000"] * 8),
        "0.5," + ",".join(["25.0000"] * 8),
        "0.75," + ",".join(["50.0000"] * 8),
        "1," + ",".join(["50.0000"] * 8),
    ]
    scatter = json.loads((plots / "fde_jerk.json").read_text())
    assert len(scatter) == 16
    assert scatter[0] == {
        "method": "BC",
        "slug": "bc",
        "split": "test",
        "FDE": 1.44,
        "Jerk": 118.37,
    }
    for png in ("success_vs_fde.png", "fde_jerk.png"):
        assert (plots / png).read_bytes()[:4] == b"\x89PNG"
    assert set(out.plots) >= {plots / "fde_jerk.json", plots / "success_vs_fde_challenge.csv"}
    # the committed JSON gives back the tables (what the README check renders from)
    from drift.report import results_from_json

    again = render_markdown(results_from_json(tmp_path / "reports" / "results.json"))
    assert again == render_markdown(collect_runs(tmp_path / "runs"))
    assert (tmp_path / "reports" / "figures.md").is_file()


def test_readme_block_replaced_idempotently(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# Title\n\nintro\n\n{README_START}\nold table\n{README_END}\n\n## After\n")
    update_readme(readme, "| new |\n")
    once = readme.read_text()
    assert once == f"# Title\n\nintro\n\n{README_START}\n| new |\n{README_END}\n\n## After\n"
    update_readme(readme, "| new |\n")
    assert readme.read_text() == once


def test_readme_without_markers_gets_a_section(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n")
    update_readme(readme, "T")
    assert readme.read_text() == f"# Title\n\n## Results\n\n{README_START}\nT\n{README_END}\n"


def test_readme_errors(tmp_path: Path) -> None:
    with pytest.raises(InputNotFoundError, match="README not found"):
        update_readme(tmp_path / "nope.md", "T")
    bad = tmp_path / "README.md"
    bad.write_text(f"{README_END}\n{README_START}\n")
    with pytest.raises(ValidationError, match="fix the markers"):
        update_readme(bad, "T")


def test_collect_errors(tmp_path: Path) -> None:
    with pytest.raises(InputNotFoundError, match="runs folder not found"):
        collect_runs(tmp_path / "absent")
    runs = tmp_path / "runs"
    runs.mkdir()
    with pytest.raises(InputNotFoundError, match=r"no \*/eval_test/metrics.json"):
        collect_runs(runs)
    folder = _write_run(runs, "a", "bc", None, "test", PAPER[("bc", None)])
    _write_run(runs, "b", "bc", None, "test", PAPER[("bc", None)])
    with pytest.raises(ValidationError, match="BC on test is already given by"):
        collect_runs(runs)
    (folder / "metrics.json").write_text("{not json")
    with pytest.raises(BagFormatError, match="not valid JSON"):
        collect_runs(runs)
    (folder / "metrics.json").write_text("[1, 2]")
    with pytest.raises(BagFormatError, match="expected a JSON object"):
        collect_runs(runs)
    (folder / "metrics.json").write_text(json.dumps({"model": "bc", "split": "test"}))
    with pytest.raises(MissingDataError, match="missing key\\(s\\) n, FDE"):
        collect_runs(runs)
    (folder / "metrics.json").write_text(
        json.dumps(
            {**json.loads((runs / "b/eval_test/metrics.json").read_text()), "split": "challenge"}
        )
    )
    with pytest.raises(ValidationError, match="says split 'challenge' but lies in eval_test"):
        collect_runs(runs)


def test_per_sample_errors(tmp_path: Path) -> None:
    with pytest.raises(InputNotFoundError, match="per-sample results not found"):
        read_per_sample(tmp_path / "per_sample.parquet")
    pq.write_table(pa.table({"sample_id": ["a"]}), tmp_path / "p.parquet")
    with pytest.raises(MissingDataError, match="missing column\\(s\\) fde, collided"):
        read_per_sample(tmp_path / "p.parquet")


def test_threshold_errors() -> None:
    with pytest.raises(ValidationError, match="need 0 < fde_step_m <= fde_max_m"):
        thresholds(ReportConfig(fde_step_m=0.0))
    np.testing.assert_allclose(
        thresholds(ReportConfig(fde_step_m=0.5, fde_max_m=2.0)), [0.5, 1, 1.5, 2]
    )


def test_grid_indices_spread_and_capped() -> None:
    assert grid_indices(10, 4) == [0, 3, 6, 9]
    assert grid_indices(2, 4) == [0, 1]
    assert grid_indices(0, 4) == []


def test_cli_report_and_readme(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    _paper_runs(tmp_path / "runs")
    (tmp_path / "README.md").write_text(f"# X\n\n{README_START}\n{README_END}\n")
    result = CliRunner().invoke(
        app, ["report", "runs", "--out", "reports", "--readme", "--no-grid"]
    )
    assert result.exit_code == 0, result.output
    readme = (tmp_path / "README.md").read_text()
    assert EXPECTED_TEST in readme
    assert (tmp_path / "reports" / "results.md").is_file()


def test_cli_warns_without_dataset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    _paper_runs(tmp_path / "runs", splits=("test",))
    result = CliRunner().invoke(app, ["report", "--dataset", "nowhere"])
    assert result.exit_code == 0, result.output
    assert "no trajectory grid" in result.output


def test_cli_errors_are_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["report", "missing-runs"])
    assert result.exit_code == 3
    # one error line, the last (a `params:` line saying which file was read may precede it)
    lines = result.stderr.strip().splitlines()
    assert [line for line in lines if line.startswith("error:")] == lines[-1:]
    assert lines[-1].startswith("error: missing-runs: runs folder not found")
    assert "Traceback" not in result.output
    result = CliRunner().invoke(app, ["report", "--params", "absent.yaml"])
    assert result.exit_code == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "absent.yaml: params file not found" in lines[0], lines


def test_trajectory_grid_from_checkpoints(tmp_path: Path, tiny_dataset: Path) -> None:
    from matplotlib.image import imread

    from drift.data import load_stats
    from drift.models.registry import build_planner, save_checkpoint

    stats = load_stats(tiny_dataset)
    small = {"ssp": {"hidden": 8, "layers": 1, "max_nodes": 32, "env_dim": 16}, "hidden": 16}
    runs = tmp_path / "runs"
    for model in ("bc", "dtg"):
        planner = build_planner(model, None, small, stats)
        save_checkpoint(runs / model, planner, {"model": model, "ablate": None}, stats)
        _write_run(runs, model, model, None, "challenge", PAPER[(model, None)])
    cfg = _cfg(tmp_path, dataset=str(tiny_dataset), grid_samples=3, grid_steps=2)
    out = write_report(cfg)
    png = tmp_path / "reports" / "plots" / "trajectories_challenge.png"
    assert png in out.plots
    height, width = imread(png).shape[:2]
    # 3 sample rows x 2 method columns of square panels
    assert 1.2 < height / width < 1.8


def test_grid_needs_checkpoints(tmp_path: Path, tiny_dataset: Path) -> None:
    from drift.errors import DataNotFoundError

    _paper_runs(tmp_path / "runs", splits=("challenge",))
    with pytest.raises(DataNotFoundError, match="pass --no-grid"):
        write_report(_cfg(tmp_path, dataset=str(tiny_dataset)))
