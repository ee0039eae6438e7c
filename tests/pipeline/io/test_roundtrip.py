"""Round trip: one simulated drive in four formats extracts to identical tables."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.io.extract import ExtractConfig, extract_bag
from pipeline.sim import api as sim


@pytest.fixture(scope="session")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("sim")
    bags = [Path(p) for p in sim.simulate(sim.SimConfig(seed=1, worlds=1, duration_s=2.0), root)]
    assert len(bags) == 4
    return bags


@pytest.fixture(scope="session")
def extracted_sim(simulated: list[Path], tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("sim_extract")
    return [extract_bag(b, out, ExtractConfig()).out_dir for b in simulated]


def test_simulated_bags_extract_with_odometry(extracted_sim: list[Path]) -> None:
    for folder in extracted_sim:
        m = json.loads((folder / "manifest.json").read_text())
        assert m["lidar"]["topic"] == "/velodyne_points"
        assert m["motion"]["kind"] == "odometry"
        assert m["extracted"]["scans"] >= 10  # 2 s at 10 Hz
        assert m["extracted"]["odom"] >= 50  # 2 s at 50 Hz
        tf = json.loads((folder / "tf_static.json").read_text())
        assert any(d["parent"] == "base_link" for d in tf)


def test_four_formats_give_identical_tables(extracted_sim: list[Path]) -> None:
    base = extracted_sim[0]
    for other in extracted_sim[1:]:
        for name in ("scans.parquet", "odom.parquet"):
            assert pq.read_table(other / name).equals(pq.read_table(base / name)), (other, name)
        tf_other = json.loads((other / "tf_static.json").read_text())
        assert tf_other == json.loads((base / "tf_static.json").read_text())
