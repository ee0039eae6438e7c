"""``drift train-all``: every row of the results table trained at once, one Ray task each.

``dvc repro`` runs its stages one after the other, so on a machine with more cores (or a
cluster) than one row uses, the rows can be trained side by side first: this command
reads the rows from ``dvc.yaml`` (the ``train`` stage's ``foreach``: key → flags), trains
each into ``runs/<key>`` with exactly the command line that stage runs, and declares each
task's CPUs as the preset's thread count. Training is seeded by (seed, step) and the
checkpoints are written byte-reproducibly, so a row trained here is the row ``dvc repro``
would train; ``dvc commit train`` then records them, and ``dvc repro`` goes on to the
evaluations and the table without training again.
"""

from __future__ import annotations

import shlex
from typing import TYPE_CHECKING, Any

import yaml

from drift.errors import DataError
from pipeline.errors import UsageError

if TYPE_CHECKING:
    from pathlib import Path


def dvc_rows(dvc_yaml: Path) -> dict[str, list[str]]:
    """The ``train`` stage's rows in ``dvc_yaml``: key → its flags (``--model X ...``)."""
    try:
        stages = yaml.safe_load(dvc_yaml.read_text())["stages"]
        rows = stages["train"]["foreach"]
    except (OSError, KeyError, TypeError, yaml.YAMLError) as err:
        raise DataError(
            f"{dvc_yaml}: no 'train' stage with a foreach of rows ({type(err).__name__}); "
            "run from the project folder or pass --dvc-yaml"
        ) from None
    return {str(k): shlex.split(str(v)) for k, v in rows.items()}


def train_row(shards: str, out: str, argv: list[str], params: str, cwd: str) -> dict[str, Any]:
    """One row: ``drift train SHARDS --out OUT ARGV --params PARAMS`` in this process."""
    import json
    import os

    from typer.testing import CliRunner

    from drift.cli import app

    os.chdir(cwd)
    result = CliRunner().invoke(
        app, ["train", shards, "--out", out, *argv, "--params", params], catch_exceptions=False
    )
    if result.exit_code != 0:
        last = (result.stderr or result.output).strip().splitlines()
        raise DataError(last[-1] if last else f"drift train exited {result.exit_code}")
    lines = [ln for ln in result.stdout.strip().splitlines() if ln.startswith("{")]
    summary: dict[str, Any] = json.loads(lines[-1]) if lines else {}
    return summary


def pick(rows: dict[str, list[str]], only: list[str] | None) -> dict[str, list[str]]:
    if not only:
        return rows
    unknown = [k for k in only if k not in rows]
    if unknown:
        raise UsageError(f"--row {unknown[0]}: not a row of dvc.yaml; rows: {', '.join(rows)}")
    return {k: rows[k] for k in only}
