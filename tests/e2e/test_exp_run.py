"""`dvc exp run --temp -S train.preset=long` works from a fresh clone (issue 15 item 9).

DVC runs a --temp experiment in another folder, where the `cache: false` outputs of the
workspace are absent and a relative `core.site_cache_dir` resolves against that folder;
the README says to export DVC_SITE_CACHE_DIR first, as the make targets do.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_dag_smoke import _fresh_clone, _tiny, _venv_env


def _named(node: Any, name: str) -> list[dict[str, Any]]:
    """Every mapping named ``name`` in `dvc exp show --json`'s nested output."""
    found = []
    if isinstance(node, dict):
        if node.get("name") == name and "data" in node:
            found.append(node)
        for value in node.values():
            found += _named(value, name)
    elif isinstance(node, list):
        for value in node:
            found += _named(value, name)
    return found


@pytest.mark.slow
def test_a_temp_experiment_trains_with_another_preset(tmp_path: Path) -> None:
    work = tmp_path / "proj"
    work.mkdir()
    _fresh_clone(work)
    params = _tiny(yaml.safe_load((work / "params.yaml").read_text()))
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "user.name=ci", "-c", "user.email=ci@example.invalid"]
    subprocess.run([*git, "commit", "-qam", "tiny"], cwd=work, check=True)
    bin_dir = Path(sys.executable).parent
    env = _venv_env(DVC_SITE_CACHE_DIR=str(work / ".dvc" / "site_cache"))
    # the long preset cut to the tiny profile's size, one row: the stage and its upstream
    long = "train.presets.long"
    small = {"max_steps": 2, "epochs": 1, "stage1_epochs": 1, "batch_size": 4,
             "val_every": 1, "val_samples": 4, "checkpoint_every": 1}  # fmt: skip
    sets = [f"{long}.{k}={v}" for k, v in small.items()]
    cmd = [bin_dir / "dvc", "exp", "run", "--temp", "-n", "long-bc", "-S", "train.preset=long"]
    for s in sets:
        cmd += ["-S", s]
    res = subprocess.run(
        [*cmd, "train@bc"], cwd=work, env=env, capture_output=True, text=True, timeout=900
    )
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    shown = subprocess.run(
        [bin_dir / "dvc", "exp", "show", "--json"],
        cwd=work, env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    (exp,) = _named(json.loads(shown.stdout), "long-bc")
    ran = exp["data"]["params"]["params.yaml"]["data"]["train"]
    assert ran["preset"] == "long" and ran["presets"]["long"]["max_steps"] == 2
    # the workspace is untouched: its params and outputs are the quick profile's
    assert yaml.safe_load((work / "params.yaml").read_text())["train"]["preset"] == "quick"
    assert not (work / "runs" / "bc" / "model.pt").exists()
