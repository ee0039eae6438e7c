"""Scale-out benchmark: the per-bag data stages on Ray, and DDP training (issue 10).

Usage: ``python bench/scale.py [--bags 4] [--duration-s 60] [--steps 40] [--work DIR]``

It simulates ``--bags`` worlds once, then runs extract → register → map → label → shard
on them three times, each into its own folder: ``--executor local`` (one process, bag
after bag), Ray with a 1-CPU local cluster and Ray with a 2-CPU one. Every stage is timed
as a subprocess (Ray's start and stop included, as a user pays them). The three datasets
must be byte-identical; the benchmark fails otherwise. Then it trains DRIFT for
``--steps`` steps on the local dataset with ``--nproc 1`` (2 threads) and ``--nproc 2``
(1 thread each; same global batch), and compares samples/s.

It prints and writes ``bench/out/scale.json``: seconds per stage and mode, the speed-ups
as ratios measured in the same run (goal: Ray 2 workers ≥ 1.7× Ray 1 worker over the
data stages on a 2-core machine), Ray's fixed cost per command, and a projection for N
machines: the per-bag work divides over min(bags, CPUs) workers, while what the driver
does (Ray start-up, the label report, writing the shards from the bags' parts) stays
serial.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
BIN = Path(sys.executable).parent
GOAL_RAY2_OVER_RAY1 = 1.7
STAGES = ("extract", "register", "map", "label", "shard")


def _cmd(stage: str, d: str) -> list[str]:
    return {
        "extract": ["extract", "--out", f"{d}/extract"],  # the bags: of params.yaml
        "register": ["register", f"{d}/extract", "--out", f"{d}/register",
                     "--report", f"{d}/reports/register.json"],
        "map": ["map", f"{d}/register", "--extract", f"{d}/extract", "--out", f"{d}/map",
                "--report", f"{d}/reports/map.json"],
        "label": ["label", f"{d}/extract", "--register", f"{d}/register", "--map", f"{d}/map",
                  "--out", f"{d}/labels", "--report", f"{d}/reports/label.json"],
        "shard": ["shard", f"{d}/labels", "--extract", f"{d}/extract", "--register",
                  f"{d}/register", "--map", f"{d}/map", "--out", f"{d}/dataset"],
    }[stage]  # fmt: skip


def _run(argv: list[str], cwd: Path, env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"bench/scale.py: {' '.join(argv)} failed:\n{done.stderr[-3000:]}")
    return seconds


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "summary.json":
            h.update(str(p.relative_to(root)).encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def _params(work: Path, mode: str, bags: int, duration: float) -> Path:
    p: dict[str, Any] = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["simulate"].update(worlds=bags, duration_s=duration, out="sim", formats=["mcap"])
    p["bags"] = ["sim/*.mcap"]
    backend, cpus = {"local": ("local", None), "ray1": ("ray", 1), "ray2": ("ray", 2)}[mode]
    p["executor"] = {"backend": backend, "num_cpus": cpus, "temp_dir": str(work / ".ray")}
    path = work / f"params_{mode}.yaml"
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    return path


def _ray_overhead(work: Path, env: dict[str, str]) -> float:
    """Seconds a command pays to start and stop a local Ray cluster (nothing to run)."""
    snippet = (
        "import os, time, ray; t=time.perf_counter(); "
        f"ray.init(num_cpus=2, include_dashboard=False, _temp_dir={str(work / '.ray')!r}); "
        "ray.shutdown(); print(time.perf_counter()-t)"
    )
    done = subprocess.run(
        [sys.executable, "-c", snippet], env=env, capture_output=True, text=True, check=True
    )
    return float(done.stdout.strip().splitlines()[-1])


def _train(work: Path, nproc: int, steps: int, env: dict[str, str]) -> dict[str, Any]:
    run = work / f"train_nproc{nproc}"
    shutil.rmtree(run, ignore_errors=True)
    params = str(work / "params_train.yaml")
    argv = [str(BIN / "drift"), "train", "local/dataset", "--out", str(run), "--max-steps",
            str(steps), "--nproc", str(nproc), "--params", params]  # fmt: skip
    seconds = _run(argv, work, env)
    summary: dict[str, Any] = json.loads((run / "train_summary.json").read_text())
    summary["wall_s"] = round(seconds, 2)
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bags", type=int, default=4)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--work", type=Path, default=Path("/tmp/drift_scale"))
    ap.add_argument("--out", type=Path, default=OUT / "scale.json")
    args = ap.parse_args()
    work: Path = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    env = {**os.environ, "DRIFT_NO_PROGRESS": "1", "RAY_USAGE_STATS_ENABLED": "0"}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    dd = str(BIN / "drift-data")
    local_params = _params(work, "local", args.bags, args.duration_s)
    sim_s = _run([dd, "simulate", "--params", str(local_params)], work, env)
    times: dict[str, dict[str, float]] = {}
    digests: dict[str, dict[str, str]] = {}
    for mode in ("local", "ray1", "ray2"):
        params = _params(work, mode, args.bags, args.duration_s)
        times[mode], digests[mode] = {}, {}
        for stage in STAGES:
            argv = [dd, *_cmd(stage, mode), "--params", str(params)]
            times[mode][stage] = round(_run(argv, work, env), 2)
        for stage, folder in zip(
            STAGES, ("extract", "register", "map", "labels", "dataset"), strict=True
        ):
            digests[mode][stage] = _digest(work / mode / folder)
        print(f"{mode}: {times[mode]}", flush=True)
    identical = {s: len({digests[m][s] for m in digests}) == 1 for s in STAGES}
    # the extract manifests name the bag's path, the same for every mode: all must agree
    total = {m: round(sum(t.values()), 2) for m, t in times.items()}
    overhead = _ray_overhead(work, env)

    p = yaml.safe_load(local_params.read_text())
    p["train"]["presets"]["quick"].update(threads=2, val_every=10_000)
    (work / "params_train.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    ddp = {n: _train(work, n, args.steps, env) for n in (1, 2)}

    ray_speedup = total["ray1"] / total["ray2"]
    per_bag = {m: {s: round(times[m][s], 2) for s in STAGES} for m in times}
    # serial part: Ray's start/stop per command, plus what did not shrink from 1 to 2 CPUs
    serial_s = len(STAGES) * overhead
    parallel_s = max(total["ray1"] - serial_s, 0.0)
    projection = {
        str(n): round(serial_s + parallel_s / min(args.bags, 2 * n), 1) for n in (1, 2, 4, 8)
    }
    result = {
        "bags": args.bags,
        "duration_s_per_bag": args.duration_s,
        "simulate_s": round(sim_s, 2),
        "seconds": per_bag,
        "total_s": total,
        "outputs_identical": identical,
        "speedup_ray2_over_ray1": round(ray_speedup, 3),
        "speedup_ray2_over_local": round(total["local"] / total["ray2"], 3),
        "goal_ray2_over_ray1": GOAL_RAY2_OVER_RAY1,
        "goal_met": ray_speedup >= GOAL_RAY2_OVER_RAY1,
        "ray_start_stop_s": round(overhead, 2),
        "projection_machines_2cpu_s": projection,
        "projection_note": (
            "per-bag work over min(bags, 2 x machines) workers; Ray start/stop per stage "
            "command stays serial, and so do the driver's label report and shard writing"
        ),
        "ddp": {
            str(n): {k: s[k] for k in ("steps", "seconds", "samples_per_s", "threads", "nproc")}
            for n, s in ddp.items()
        },
        "speedup_ddp2_over_ddp1": round(
            ddp[2]["samples_per_s"] / max(ddp[1]["samples_per_s"], 1e-9), 3
        ),
        "machine": f"{os.cpu_count()} CPUs",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    if not all(identical.values()):
        sys.exit(f"bench/scale.py: outputs differ between executors: {identical}")


if __name__ == "__main__":
    main()
