"""`dvc repro` on a team's own bags, set up through params.yaml and a robot profile alone.

The bags are simulated ROS1 .bag files with their truth side files removed: to the
pipeline they are logs like any other. Nothing in dvc.yaml is edited.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_dag_smoke import _fresh_clone, _tiny, _venv_env

from pipeline.sim.bagwriter import TOPICS

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_dvc_repro_runs_on_own_bags_through_params_alone(tmp_path: Path) -> None:
    work = tmp_path / "proj"
    work.mkdir()
    _fresh_clone(work)
    bin_dir = Path(sys.executable).parent
    env = _venv_env()
    # the team's logs: a ROS1 bag in a folder of their own, with no simulator side files
    logs = work / "logs"
    sim = [bin_dir / "drift-data", "simulate", "--out", str(tmp_path / "sim"), "--worlds", "1",
           "--duration-s", "14", "--seed", "3", "--formats", "bag"]  # fmt: skip
    subprocess.run(sim, cwd=work, env=env, check=True, capture_output=True)
    logs.mkdir()
    shutil.copy2(tmp_path / "sim" / "world_000.bag", logs / "run_01.bag")
    # their robot: the shipped profile with the topics named rather than auto-detected
    profile = yaml.safe_load((work / "robots" / "husky_sim.yaml").read_text())
    lidar = next(t for t in TOPICS if "points" in t or "velodyne" in t)
    odom = next(t for t, kind in TOPICS.items() if kind.endswith("Odometry"))
    profile.update(name="rover", lidar_topic=lidar, odom_topic=odom)
    (work / "robots" / "rover.yaml").write_text(yaml.safe_dump(profile, sort_keys=False))
    params = _tiny(yaml.safe_load((work / "params.yaml").read_text()))
    params.update(bags=["logs/*.bag"], robot="rover")
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    dvc_yaml = (work / "dvc.yaml").read_bytes()

    res = subprocess.run(
        [bin_dir / "dvc", "repro", "filter-challenge"],
        cwd=work, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    assert (work / "dvc.yaml").read_bytes() == dvc_yaml
    # no drive was simulated, and the truth folder is empty of truth
    assert sorted(p.name for p in (work / "data" / "sim").iterdir()) == [
        "NO_SIMULATION.md",
        "truth",
    ]
    assert [p.name for p in (work / "data" / "sim" / "truth").iterdir()] == ["NO_SIMULATION.md"]
    assert (
        json.loads((work / "reports" / "pipeline" / "simulate.json").read_text())["simulated"]
        is False
    )
    # the bag was read with the profile's topics, and nothing was scored against truth
    (folder,) = [p for p in (work / "extract").iterdir() if p.is_dir()]
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["source"] == "logs/run_01.bag"
    text = json.dumps(manifest)
    assert lidar in text and odom in text
    for stage in ("register", "map"):
        report = json.loads((work / "reports" / "pipeline" / f"{stage}.json").read_text())
        assert "ground_truth" not in json.dumps(report), stage
    info = json.loads((work / "dataset" / "meta" / "info.json").read_text())
    assert info["counts"]["train"] > 0 and info["counts"]["test"] > 0
    # DVC tracks the profile's fields that each stage reads
    lock = yaml.safe_load((work / "dvc.lock").read_text())["stages"]
    assert lock["extract"]["params"]["robots/rover.yaml"]["lidar_topic"] == lidar
    assert lock["map"]["params"]["robots/rover.yaml"]["footprint_radius_m"] == 0.35
