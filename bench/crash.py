"""Crash-safety benchmark: kill -9 every stage at random points, re-run, compare (issue 11).

Usage: ``python bench/crash.py [--kills 20] [--duration-s 20] [--work DIR] [--stages ...]``

It simulates one short bag and runs every bag-to-shards stage once, uninterrupted, as
the reference (``ref/``), timing each; ``simulate`` itself is killed the same way, against
that first simulation. Then, per stage, ``--kills`` times: start the
stage into a fresh folder, ``SIGKILL`` its process group at a random point of its
current wall time (uniform in 10-95 %, seeded; the reference run's time at first, then the
last full re-run's, since the machine's load varies), look at what is there, and re-run
it plainly. A case passes when nothing under an output name was partial at the kill (every
visible file byte-identical to the reference) and the re-run gave exactly the
reference's files (no temp left behind). The training stage is killed the same way on
a small dataset and resumed with ``--resume`` when it left a ``last.pt``; its weights
must match the uninterrupted run's byte for byte. ``eval`` is killed while it scores
that run's checkpoint on the test split and re-run plainly; its ``per_sample.parquet``
and ``trajectories.png`` must match, and its ``metrics.json`` too but for the timings
(the train split where the short bag holds no test block).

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
from typing import TYPE_CHECKING, Any

import yaml

if TYPE_CHECKING:
    from collections.abc import Callable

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
#: eval's figures that are wall-clock timings, left out of the comparison
TIMINGS = ("latency_s", "latency_device", "latency_threads")


def _digest(p: Path) -> str:
    if p.name == "metrics.json":  # eval's: the same figures, but for its timings
        got = {k: v for k, v in json.loads(p.read_text()).items() if k not in TIMINGS}
        return hashlib.sha256(json.dumps(got, sort_keys=True).encode()).hexdigest()
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): _digest(p) for p in sorted(root.rglob("*")) if p.is_file()}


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


def _data_stage(
    work: Path, stage: str, kills: int, ref_s: float, rng: random.Random
) -> dict[str, Any]:
    return _killed_runs(work, work / "ref" / stage, lambda name: _argv(stage, name),
                        f"killed/{stage}", kills, ref_s, rng)  # fmt: skip


def _killed_runs(
    work: Path,
    ref: Path,
    argv: Callable[[str], list[str]],
    prefix: str,
    kills: int,
    ref_s: float,
    rng: random.Random,
    outputs: Callable[[str], Path] | None = None,
) -> dict[str, Any]:
    """``kills`` cases of: run ``argv(name)``, kill it, look, re-run it, compare with ``ref``.

    ``outputs(name)`` is the folder that the command writes (``work / name`` unless given)."""
    expected = _files(ref)
    cases = []
    est = ref_s  # the stage's wall time now: each case's full re-run updates it (load varies)
    for k in range(kills):
        name = f"{prefix}-{k}"
        after = rng.uniform(0.10, 0.95) * est
        hit = _kill(argv(name), work, after)
        out = outputs(name) if outputs else work / name
        seen = _files(out) if out.exists() else {}
        partial = [
            rel for rel, d in seen.items()
            if not any(part.startswith(".") for part in Path(rel).parts) and expected.get(rel) != d
        ]  # fmt: skip
        est = _run(argv(name), work)
        cases.append({"kill_s": round(after, 2), "running": hit, "partial": partial,
                      "rerun_identical": _files(out) == expected})  # fmt: skip
        shutil.rmtree(out)
    return _tally(cases, ref_s)


def _train_stage(work: Path, kills: int, rng: random.Random) -> dict[str, Any]:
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


def _eval_stage(work: Path, kills: int, rng: random.Random) -> dict[str, Any]:
    # a short bag may hold no test block; the train split is scored the same way
    split = "test" if any((work / "ref/shard/test").glob("*.parquet")) else "train"

    def argv(name: str) -> list[str]:
        return [str(BIN / "drift"), "eval", "ref/train", "ref/shard", "--split", split,
                "--params", "params_train.yaml", "--out", f"{name}/metrics.json"]  # fmt: skip

    ref_s = _run(argv("ref/eval"), work)
    out = _killed_runs(work, work / "ref" / "eval", argv, "killed/eval", kills, ref_s, rng)
    return {"split": split, **out}


def _print(stage: str, r: dict[str, Any]) -> None:
    line = f"{stage}: {r['rerun_identical']}/{r['kills']} identical, "
    print(f"{line}{r['left_partial_file']} partial, {r['hit_running']} hit", flush=True)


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
    ap.add_argument("--stages", nargs="*", default=["simulate", *DATA_STAGES, "train", "eval"])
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

    def sim(out: str) -> list[str]:
        return [str(BIN / "drift-data"), "simulate", "--out", out, "--worlds", "1",
                "--duration-s", str(args.duration_s)]  # fmt: skip

    sim_s = _run(sim("sim"), work)
    rng = random.Random(args.seed)
    result: dict[str, Any] = {"kills_per_stage": args.kills, "bag_s": args.duration_s}
    if "simulate" in args.stages:
        result["simulate"] = _killed_runs(
            work, work / "sim", sim, "killed/simulate", args.kills, sim_s, rng
        )
        _print("simulate", result["simulate"])
    for stage in DATA_STAGES:
        ref_s = _run(_argv(stage, f"ref/{stage}"), work)
        if stage in args.stages:
            result[stage] = _data_stage(work, stage, args.kills, ref_s, rng)
            _print(stage, result[stage])
    if "train" in args.stages or "eval" in args.stages:  # eval scores the reference run
        train = _train_stage(work, args.kills if "train" in args.stages else 0, rng)
        if "train" in args.stages:
            result["train"] = train
            print(f"train: {train['rerun_identical']}/{train['kills']} identical, "
                  f"resumed {train['resumed']}")  # fmt: skip
    if "eval" in args.stages:
        result["eval"] = _eval_stage(work, args.kills, rng)
        _print("eval", result["eval"])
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
