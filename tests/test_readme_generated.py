"""The README's figures are generated: each block must equal what its committed source gives.

`make readme` (`drift report --readme`) pastes the Table I block from the runs and the
measured-figures block from ``reports/``; these tests re-render both from the committed
``reports/`` files, so a hand edit, or a report committed without re-pasting, fails.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from drift.figures import FIGURES_END, FIGURES_START, render_figures
from drift.report import README_END, README_START, readme_block, render_markdown, results_from_json
from pipeline.errors import ExitCode

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_results_block_is_the_committed_results_json() -> None:
    results = ROOT / "reports" / "results.json"
    if not results.is_file():
        pytest.fail("reports/results.json is missing: run `dvc repro`, then `make readme`")
    block = readme_block(README, README_START, README_END)
    assert block is not None, "README.md lacks the results markers"
    assert block == render_markdown(results_from_json(results)).strip(), (
        "README's results block differs from reports/results.json: run `make readme`"
    )


def test_figures_block_is_the_committed_reports() -> None:
    block = readme_block(README, FIGURES_START, FIGURES_END)
    assert block is not None, "README.md lacks the figures markers"
    assert block == render_figures(ROOT / "reports").strip(), (
        "README's figures block differs from reports/: run `make readme`"
    )


def test_exit_code_table_matches_the_code() -> None:
    text = README.read_text()
    table = text.split("### Exit codes", 1)[1].split("\n## ", 1)[0]
    codes = {int(m.group(1)) for m in re.finditer(r"^\| (\d+) \|", table, re.MULTILINE)}
    assert codes == {int(c) for c in ExitCode} | {1}, (
        "README exit-code table and pipeline.errors.ExitCode (plus 1, internal error) differ"
    )
