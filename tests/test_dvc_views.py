"""What `dvc metrics show` and `dvc plots show` list (issue 15): headline figures, one line
per row, and training curves with every row in one chart."""

from __future__ import annotations

from pathlib import Path

import yaml

from drift.report import HEADLINE, METHODS, SPLITS

ROOT = Path(__file__).resolve().parents[1]


def _dag() -> dict:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())


def _entries(stage: dict, field: str) -> list[str]:
    body = stage.get("do", stage)
    return [next(iter(e)) if isinstance(e, dict) else e for e in body.get(field, [])]


def test_only_the_headline_files_are_metrics() -> None:
    stages = _dag()["stages"]
    declared = {name: _entries(st, "metrics") for name, st in stages.items()}
    assert {n for n, m in declared.items() if m} == {"report"}
    # a line per (split, row) of Table I, so that the table stays a few columns wide
    want = {f"${{report.out}}/metrics/{s}/{m.slug}.json" for s in SPLITS for m in METHODS}
    assert set(declared["report"]) == want
    # the per-bag reports and per-run details are still outputs of their stages
    assert "reports/pipeline/label.json" in _entries(stages["label"], "outs")
    assert "runs/${key}/train_summary.json" in _entries(stages["train"], "outs")
    assert len(HEADLINE) <= 6


def test_training_curves_put_every_row_in_one_chart() -> None:
    dag = _dag()
    runs = [f"runs/{key}/" for key in dag["stages"]["train"]["foreach"]]
    charts = {next(iter(p)): p[next(iter(p))] for p in dag["plots"] if isinstance(p, dict)}
    for title in ("Training loss (every row)", "Validation FDE (every row)"):
        files = list(charts[title]["y"])
        assert len(files) == len(runs)
        assert all(any(f.startswith(r) for f in files) for r in runs)
    # the train stage no longer declares per-run plots (one chart per run and metric)
    assert not _entries(dag["stages"]["train"], "plots")
