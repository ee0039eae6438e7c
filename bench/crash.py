"""Crash-safety benchmark: kill -9 every stage at random points, re-run, compare (issue 11).

Usage: ``python bench/crash.py [--kills 20] [--duration-s 20] [--work DIR] [--stages ...]``

It simulates one short bag and runs every bag-to-shards stage once, uninterrupted, as
the reference (``ref/``), timing each. Then, per stage, ``--kills`` times: start the
stage into a fresh folder, ``SIGKILL`` its process group at a random point of its
current wall time (uniform in 10-95 %, seeded; the reference run's time at first, then the
last full re-run's, since the machine's load varies), look at what is there, and re-run
it plainly. A case passes when nothing under an output name was partial at the kill (every
visible file byte-identical to the reference) and the re-run gave exactly the
reference's files (no temp left behind). The training stage is killed the same way on
a small dataset and resumed with ``--resume`` when it left a ``last.pt``; its weights
must match the uninterrupted run's byte for byte.

Prints and writes ``bench/out/crash.json``: per stage, the kills, how many hit a running
process, how many left a partial file, how many re-runs matched, and the kill times.
The tests (tests/e2e/test_kill_resume.py, tests/drift/test_kill_train_eval.py) cover a
few fixed points per stage; this covers many random ones.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
BIN = Path(sys.executable).parent
ENV = {**os.environ, "DRIFT_NO_PROGRESS": "1", "COLUMNS": "300"}
DATA_STAGES = {
    "extract": "extract sim/world_000.mcap --out {out}",
    "register": "register ref/extract --out {out} --report {report}",
    "map": "map ref/register --extract ref/extract --out {out} --report {report}",
    "label": "label ref/extract --register ref/register --map ref/map --out {out} "
    "--report {report}",
    "shard": "shard ref/label --extract ref/extract --register ref/register --map ref/map "
    "--out {out}",
}
TRAIN_OUTS = ("model.pt", "config.json", "stats.json")


def _files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _argv(stage: str, out: str) -> list[str]:
    report = f"reports/{out.replace('/', '_')}.json"
    return [str(BIN / "drift-data"), *DATA_STAGES[stage].format(out=out, report=report).split()]


def _run(argv: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, env=ENV, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"bench/crash.py: {' '.join(argv)} failed:\n{done.stderr[-2000:]}")
    return time.perf_counter() - t0


def _kill(argv: list[str], cwd: Path, after_s: float) -> bool:
    """Start ``argv``, SIGKILL its group after ``after_s``; whether it was still running."""
    proc = subprocess.Popen(
        argv, cwd=cwd, env=ENV, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    time.sleep(after_s)
    running = proc.poll() is None
    if running:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return running


def _data_stage(work: Path, stage: str, kills: int, ref_s: float, rng: random.Random) -> dict:
    expected = _files(work / "ref" / stage)
    cases = []
    est = ref_s  # the stage's wall time now: each case's full re-run updates it (load varies)
    for k in range(kills):
        name = f"killed/{stage}-{k}"
        after = rng.uniform(0.10, 0.95) * est
        hit = _kill(_argv(stage, name), work, after)
        out = work / name
        seen = _files(out) if out.exists() else {}
        partial = [
            rel for rel, d in seen.items()
            if not any(part.startswith(".") for part in Path(rel).parts) and expected.get(rel) != d
        ]  # fmt: skip
        est = _run(_argv(stage, name), work)
        cases.append({"kill_s": round(after, 2), "running": hit, "partial": partial,
                      "rerun_identical": _files(out) == expected})  # fmt: skip
        shutil.rmtree(out)
    return _tally(cases, ref_s)


def _train_stage(work: Path, kills: int, rng: random.Random) -> dict:
    argv = [str(BIN / "drift"), "train", "ref/shard", "--model", "drift", "--params",
            "params_train.yaml", "--out"]  # fmt: skip
    ref_s = _run([*argv, "ref/train"], work)
    expected = {n: hashlib.sha256((work / "ref/train" / n).read_bytes()).hexdigest()
                for n in TRAIN_OUTS}  # fmt: skip
    cases = []
    for k in range(kills):
        out = work / f"killed/train-{k}"
        after = rng.uniform(0.10, 0.95) * ref_s
        hit = _kill([*argv, str(out)], work, after)
        resume = ["--resume"] if (out / "last.pt").is_file() else []
        _run([*argv, str(out), *resume], work)
        got = {n: hashlib.sha256((out / n).read_bytes()).hexdigest() for n in TRAIN_OUTS}
        cases.append({"kill_s": round(after, 2), "running": hit, "resumed": bool(resume),
                      "partial": [], "rerun_identical": got == expected})  # fmt: skip
        shutil.rmtree(out)
    return _tally(cases, ref_s)


def _tally(cases: list[dict[str, Any]], ref_s: float) -> dict[str, Any]:
    return {
        "reference_s": round(ref_s, 2),
        "kills": len(cases),
        "hit_running": sum(c["running"] for c in cases),
        "left_partial_file": sum(bool(c["partial"]) for c in cases),
        "rerun_identical": sum(c["rerun_identical"] for c in cases),
        "resumed": sum(c.get("resumed", False) for c in cases),
        "cases": cases,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stages", nargs="*", default=[*DATA_STAGES, "train"])
    ap.add_argument("--work", type=Path, default=Path("/tmp/drift_crash"))
    ap.add_argument("--out", type=Path, default=OUT / "crash.json")
    args = ap.parse_args()
    work: Path = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    params = {
        "simulate": {"rate_hz": 5.0, "azimuth_step_deg": 0.4, "formats": ["mcap"]},
        "split": {"block_m": 4.0},
    }
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    quick = p["train"]["presets"]["quick"]
    quick.update(max_steps=40, checkpoint_every=5, val_every=20, threads=1, batch_size=8)
    (work / "params_train.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    sim = ["simulate", "--out", "sim", "--worlds", "1", "--duration-s", str(args.duration_s)]
    _run([str(BIN / "drift-data"), *sim], work)
    rng = random.Random(args.seed)
    result: dict[str, Any] = {"kills_per_stage": args.kills, "bag_s": args.duration_s}
    for stage in DATA_STAGES:
        ref_s = _run(_argv(stage, f"ref/{stage}"), work)
        if stage in args.stages:
            result[stage] = _data_stage(work, stage, args.kills, ref_s, rng)
            r = result[stage]
            line = f"{stage}: {r['rerun_identical']}/{r['kills']} identical, "
            print(f"{line}{r['left_partial_file']} partial, {r['hit_running']} hit", flush=True)
    if "train" in args.stages:
        result["train"] = _train_stage(work, args.kills, rng)
        r = result["train"]
        print(f"train: {r['rerun_identical']}/{r['kills']} identical, resumed {r['resumed']}")
    ok = all(
        v["rerun_identical"] == v["kills"] and v["left_partial_file"] == 0
        for k, v in result.items() if isinstance(v, dict)
    )  # fmt: skip
    result["all_passed"] = ok
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, dict)}))
    if not ok:
        sys.exit(1)


if __name__ == "__main__":
    main()
