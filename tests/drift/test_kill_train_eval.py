"""kill -9 during ``drift train`` and ``drift eval``, then a re-run: the outputs are the
bytes of an uninterrupted run, and nothing partial lies under an output name (issue 11).

Training resumes from its last checkpoint (``--resume`` when ``last.pt`` exists) and,
since a step's batch, noise and augmentation depend only on (seed, step), lands on the
uninterrupted run's weights. Evaluation is simply re-run. Timings (``latency_s`` in
metrics.json, train_summary.json, dvclive's logs) are not compared.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "DRIFT_NO_PROGRESS": "1", "COLUMNS": "300"}
TRAIN_OUTS = ("model.pt", "config.json", "stats.json")
EVAL_OUTS = ("per_sample.parquet", "metrics.json")
TIMINGS = ("latency_s", "latency_device", "latency_threads")


def _digest(path: Path) -> str:
    if path.name == "metrics.json":
        m = {k: v for k, v in json.loads(path.read_text()).items() if k not in TIMINGS}
        return hashlib.sha256(json.dumps(m, sort_keys=True).encode()).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def setup(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    root = tmp_path_factory.mktemp("killtrain")
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    quick = p["train"]["presets"]["quick"]
    quick.update(max_steps=60, checkpoint_every=5, val_every=20, threads=1, batch_size=8)
    quick["model"]["ssp"].update(max_nodes=64, hidden=16)
    quick["model"]["gtgru"].update(hidden=32, attn_dim=16, k_env=8)
    params = root / "params.yaml"
    params.write_text(yaml.safe_dump(p, sort_keys=False))
    train = [str(BIN / "drift"), "train", str(tiny_dataset), "--model", "drift",
             "--params", str(params), "--out"]  # fmt: skip
    ref = root / "ref"
    t0 = time.perf_counter()
    subprocess.run([*train, str(ref)], env=ENV, check=True, capture_output=True)
    train_s = time.perf_counter() - t0
    evaluate = [str(BIN / "drift"), "eval", str(ref), str(tiny_dataset), "--split", "test",
                "--params", str(params), "--out"]  # fmt: skip
    subprocess.run([*evaluate, str(root / "ref_eval" / "metrics.json")], env=ENV, check=True)
    return {"root": root, "train": train, "eval": evaluate, "train_s": train_s}


def _kill_after(argv: list[str], seconds: float) -> None:
    proc = subprocess.Popen(
        argv, env=ENV, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    time.sleep(seconds)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.parametrize("fraction", [0.75])
def test_killed_training_resumes_to_the_uninterrupted_weights(
    setup: dict[str, object], fraction: float
) -> None:
    """Killed at three quarters of the uninterrupted run's wall time (start-up included),
    so it usually finds checkpoints to resume from; bench/crash.py covers 20 random
    points."""
    root, train = Path(str(setup["root"])), list(setup["train"])  # type: ignore[call-overload]
    out = root / f"killed_{fraction}"
    _kill_after([*train, str(out)], fraction * float(str(setup["train_s"])))
    expected = {n: _digest(root / "ref" / n) for n in TRAIN_OUTS}
    from drift.models.registry import read_weights

    for name in (*TRAIN_OUTS, "last.pt"):  # what lies under an output name is whole
        if (out / name).is_file():
            if name.endswith(".pt"):
                read_weights(out / name)  # raises on a truncated or corrupt file
            else:
                json.loads((out / name).read_text())
    resume = ["--resume"] if (out / "last.pt").is_file() else []
    done = subprocess.run([*train, str(out), *resume], env=ENV, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert {n: _digest(out / n) for n in TRAIN_OUTS} == expected, resume
    assert not [p for p in out.iterdir() if p.name.startswith(".") and "tmp" in p.name]


@pytest.mark.parametrize("kill_after_s", [2.5])
def test_killed_evaluation_reruns_to_the_same_files(
    setup: dict[str, object], kill_after_s: float
) -> None:
    root, evaluate = Path(str(setup["root"])), list(setup["eval"])  # type: ignore[call-overload]
    out = root / f"eval_killed_{kill_after_s}"
    expected = {n: _digest(root / "ref_eval" / n) for n in EVAL_OUTS}
    _kill_after([*evaluate, str(out / "metrics.json")], kill_after_s)
    if out.exists():  # whatever lies under an output name is whole
        for name in EVAL_OUTS:
            if (out / name).is_file():
                assert _digest(out / name) == expected[name], f"partial {name}"
    done = subprocess.run(
        [*evaluate, str(out / "metrics.json")], env=ENV, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert {n: _digest(out / n) for n in EVAL_OUTS} == expected
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
