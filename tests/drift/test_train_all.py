"""``drift train-all``: the rows of dvc.yaml trained side by side as Ray tasks give the
checkpoints that the train stage's own command line gives, byte for byte, so ``dvc
repro`` after ``dvc commit train`` produces the same table (issue 10)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "DRIFT_NO_PROGRESS": "1", "RAY_USAGE_STATS_ENABLED": "0"}


def test_rows_on_ray_match_the_train_stage(tiny_dataset: Path, tmp_path: Path) -> None:
    ray_tmp = Path(tempfile.mkdtemp(prefix="rayt", dir="/tmp"))
    try:
        p = yaml.safe_load((ROOT / "params.yaml").read_text())
        quick = p["train"]["presets"]["quick"]
        quick.update(max_steps=2, threads=1, batch_size=8, val_every=100, val_samples=8)
        quick["model"]["ssp"].update(max_nodes=64, hidden=16)
        p["executor"] = {"backend": "local", "num_cpus": 2, "temp_dir": str(ray_tmp)}
        (tmp_path / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
        rows = {"drift": "--model drift", "bc_like": "--model bc"}
        (tmp_path / "dvc.yaml").write_text(
            yaml.safe_dump({"stages": {"train": {"foreach": rows, "do": {"cmd": "unused"}}}})
        )
        drift = str(BIN / "drift")
        done = subprocess.run(
            [drift, "train-all", str(tiny_dataset), "--executor", "ray"],
            cwd=tmp_path, env=ENV, capture_output=True, text=True,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        for key, flags in rows.items():
            alone = tmp_path / "alone" / key
            subprocess.run(
                [drift, "train", str(tiny_dataset), "--out", str(alone), *flags.split(),
                 "--params", "params.yaml"],
                cwd=tmp_path, env=ENV, check=True, capture_output=True,
            )  # fmt: skip
            for name in ("model.pt", "config.json", "stats.json"):
                a = (tmp_path / "runs" / key / name).read_bytes()
                assert a == (alone / name).read_bytes(), (key, name)
        bad = subprocess.run(
            [drift, "train-all", str(tiny_dataset), "--row", "nope"],
            cwd=tmp_path, env=ENV, capture_output=True, text=True,
        )  # fmt: skip
        assert bad.returncode == 2 and "--row nope: not a row of dvc.yaml" in bad.stderr
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
