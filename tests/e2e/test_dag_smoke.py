"""The whole DAG through `dvc repro` on a tiny profile: simulated bag to Table I."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def _tiny(params: dict[str, Any]) -> dict[str, Any]:
    p = json.loads(json.dumps(params))
    p["simulate"].update(worlds=1, duration_s=14.0, formats=["mcap"], seed=3)
    p["label"].update(goals_per_anchor=2, test_goal_min_m=6.0, train_goal_max_m=30.0)
    # a 14 s wander stays within a few metres: small blocks, so both splits get anchors
    p["split"].update(block_m=4.0, test_fraction=0.5)
    # every test sample is "challenging", so the challenge split is never empty here
    p["challenge"].update(width_m=100.0)
    quick = p["train"]["presets"]["quick"]
    quick.update(max_steps=2, epochs=1, stage1_epochs=1, batch_size=4, val_every=1,
                 val_samples=4, checkpoint_every=1)  # fmt: skip
    p["eval"].update(latency_runs=2, plot_samples=2, batch_size=8)
    p["report"].update(grid_samples=2)
    return p


def _fresh_clone(dst: Path) -> None:
    """What `git clone` of this checkout gives: its tracked (and untracked, not ignored)
    files, none of the ignored outputs, a new git repository with one commit."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT, capture_output=True, check=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    git = ["git", "-c", "user.name=ci", "-c", "user.email=ci@example.invalid"]
    subprocess.run([*git, "init", "-q"], cwd=dst, check=True)
    subprocess.run([*git, "add", "-A"], cwd=dst, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "clone"], cwd=dst, check=True)


def _venv_env(**extra: str) -> dict[str, str]:
    """This environment for a DAG run in a clone: the suite's venv first on PATH, no
    virtualenv or PYTHONPATH of the caller's, no analytics or progress bars, one thread."""
    bin_dir = Path(sys.executable).parent
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env.update(
        PATH=f"{bin_dir}{os.pathsep}{env.get('PATH', '')}",
        DVC_NO_ANALYTICS="1",
        DRIFT_NO_PROGRESS="1",
        OMP_NUM_THREADS="1",
        **extra,
    )
    return env


def _plain_path() -> str:
    """The caller's PATH without any virtualenv's bin folder (a newcomer's shell)."""
    venv_bins = {str(Path(sys.executable).parent), str(Path(sys.prefix) / "bin")}
    if os.environ.get("VIRTUAL_ENV"):
        venv_bins.add(str(Path(os.environ["VIRTUAL_ENV"]) / "bin"))
    keep = [d for d in os.environ.get("PATH", "").split(os.pathsep) if d and d not in venv_bins]
    return os.pathsep.join(keep or ["/usr/bin", "/bin"])


@pytest.mark.slow
def test_make_repro_runs_the_whole_chain_from_a_fresh_clone(tmp_path: Path) -> None:
    """`make repro` as the README says it, in a fresh clone, with no venv on PATH.

    The clone reuses this suite's installed venv (``VENV=``) instead of installing a
    second one; its pyproject.toml and requirements.lock (the stamp's prerequisites) are
    dated back so the install stamp counts as fresh.
    What is under test is the recipe: that `dvc repro`'s stage shells find drift-data
    and drift without an activated venv.
    """
    work = tmp_path / "proj"
    work.mkdir()
    _fresh_clone(work)
    params = yaml.safe_load((work / "params.yaml").read_text())
    (work / "params.yaml").write_text(yaml.safe_dump(_tiny(params), sort_keys=False))
    for name in ("pyproject.toml", "requirements.lock"):
        os.utime(work / name, (0, 0))
    venv = Path(sys.prefix)
    assert (venv / ".installed").exists() or (venv / "bin" / "dvc").exists()
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env.update(
        PATH=_plain_path(),
        DVC_NO_ANALYTICS="1",
        DRIFT_NO_PROGRESS="1",
        MPLBACKEND="Agg",
        OMP_NUM_THREADS="1",
    )
    # the committed .dvc/config keeps DVC's site cache inside the clone
    assert "site_cache_dir" in (work / ".dvc" / "config").read_text()
    make = ["make", "--no-print-directory", "repro", f"VENV={venv}"]
    res = subprocess.run(make, cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    assert "Running stage 'simulate'" in res.stdout
    # the suite's venv was reused, not reinstalled into
    assert "pip install" not in res.stdout, res.stdout[:2000]

    results = json.loads((work / "reports" / "results.json").read_text())
    text = json.dumps(results)
    for name in ("bc", "cvae", "s2tnet", "dtg", "drift"):
        assert name in text
    md = (work / "reports" / "results.md").read_text()
    assert "ISR" in md and "FDE" in md and "dt" in md
    info = json.loads((work / "dataset" / "meta" / "info.json").read_text())
    assert info["counts"]["train"] > 0
    assert info["counts"]["test"] > 0
    ch = json.loads((work / "reports" / "challenge" / "challenge.json").read_text())
    assert ch["subset_size"] > 0
    _labels_pass_design_sanity(work)
    # a second `make repro` has nothing to do
    again = subprocess.run(make, cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    assert "Running stage" not in again.stdout


def _labels_pass_design_sanity(work: Path) -> None:
    """DESIGN §6 on the data the DAG made: the ground truth scores PCR 0, ISR 100, FDE 0.

    (The straight-line check needs scenes with obstacles across the way; a 14 s drive
    may have none, so it is measured on the default data and reported, not asserted.)
    """
    import numpy as np

    from drift.metrics import MetricsConfig, obstacle_band, sanity_ground_truth
    from pipeline.shards.reader import ShardReader

    cfg = MetricsConfig()
    reader = ShardReader(work / "dataset")
    for split in ("train", "test"):
        d = reader.read(split, ["traj_gt", "goal_local", "lidar_xyz"])
        gt = np.stack([np.asarray(t, dtype=np.float64).reshape(16, 2) for t in d["traj_gt"]])
        goal = np.stack([np.asarray(g, dtype=np.float64) for g in d["goal_local"]])
        obst = [obstacle_band(np.asarray(x).reshape(-1, 3), cfg) for x in d["lidar_xyz"]]
        s = sanity_ground_truth(gt, goal, obst, cfg)
        assert s["PCR"] == 0.0 and s["ISR"] == 100.0 and s["FDE"] == 0.0, (split, s)
    report = json.loads((work / "reports" / "pipeline" / "label.json").read_text())
    for bag in report["bags"].values():
        check = bag["own_cloud_check"]
        assert check["checked"] > 0
        # re-planning saves almost every label the map alone got wrong
        assert check.get("label_hits_own_cloud", 0) <= 0.05 * check["checked"]
