"""One answer per input: the chain run twice on the same bag gives byte-identical data files.

Data files are everything under the stage folders (extract/, register/, map/, labels/,
dataset/): Parquet tables, map.pcd, occupancy grids and images, the per-bag report.json
files (read by later stages; they hold no timings) and the dataset's meta/*.json. The
summaries and reports (``--report``, here under reports/) carry wall-clock
timings and are not compared.
"""

from __future__ import annotations

import hashlib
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
DRIFT_DATA = str(Path(sys.executable).parent / "drift-data")
STAGES = ("extract", "register", "map", "labels", "dataset")


def _tiny_params(dst: Path) -> Path:
    """params.yaml with test_dag_smoke's tiny label/split settings, so a 14 s bag has both
    splits; 4 m split blocks, as such a drive now stays within about 6 m x 5 m."""
    p: dict[str, Any] = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["label"].update(goals_per_anchor=2, test_goal_min_m=6.0, train_goal_max_m=30.0)
    p["split"].update(block_m=4.0, test_fraction=0.5)
    out = dst / "params.yaml"
    out.write_text(yaml.safe_dump(p, sort_keys=False))
    return out


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> None:
    res = subprocess.run(
        [DRIFT_DATA, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, f"{args[0]}: {res.stdout[-2000:]}{res.stderr[-2000:]}"


def _chain(work: Path, root: str, bag: Path, params: Path, env: dict[str, str]) -> None:
    r = work / root
    p = ["--params", str(params)]
    _run(["extract", str(bag), "--out", f"{r}/extract", *p], work, env)
    _run(
        [
            "register", f"{r}/extract", "--out", f"{r}/register",
            "--report", f"{r}/reports/register.json", *p,
        ],
        work, env,
    )  # fmt: skip
    _run(
        [
            "map", f"{r}/register", "--extract", f"{r}/extract", "--out", f"{r}/map",
            "--report", f"{r}/reports/map.json", *p,
        ],
        work, env,
    )  # fmt: skip
    _run(
        [
            "label", f"{r}/extract", "--register", f"{r}/register", "--map", f"{r}/map",
            "--out", f"{r}/labels", "--report", f"{r}/reports/label.json", *p,
        ],
        work, env,
    )  # fmt: skip
    _run(
        [
            "shard", f"{r}/labels", "--extract", f"{r}/extract", "--register", f"{r}/register",
            "--map", f"{r}/map", "--out", f"{r}/dataset", *p,
        ],
        work, env,
    )  # fmt: skip


def _digests(root: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for stage in STAGES:
        for f in sorted((root / stage).rglob("*")):
            if f.is_file():
                out[str(f.relative_to(root))] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


@pytest.mark.slow
def test_chain_twice_gives_byte_identical_data_files(tmp_path: Path) -> None:
    assert Path(DRIFT_DATA).exists(), "drift-data is not installed next to this interpreter"
    env = dict(os.environ)
    env.update(DRIFT_NO_PROGRESS="1", MPLBACKEND="Agg", OMP_NUM_THREADS="2")
    params = _tiny_params(tmp_path)
    _run(
        [
            "simulate", "--out", str(tmp_path / "sim"), "--worlds", "1", "--duration-s", "14",
            "--formats", "mcap", "--seed", "3", "--params", str(params),
        ],
        tmp_path, env,
    )  # fmt: skip
    (bag,) = sorted((tmp_path / "sim").glob("*.mcap"))
    for root in ("a", "b"):
        _chain(tmp_path, root, bag, params, env)

    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert sorted(a) == sorted(b)
    for stage in STAGES:  # every stage wrote something
        assert any(k.startswith(f"{stage}/") for k in a), stage
    differ = sorted(k for k in a if a[k] != b[k])
    assert not differ, f"data files differ between two runs: {differ}"
    info = json.loads((tmp_path / "a" / "dataset" / "meta" / "info.json").read_text())
    assert info["counts"]["train"] > 0 and info["counts"]["test"] > 0
    shutil.rmtree(tmp_path / "b")
