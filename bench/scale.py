"""Scale-out benchmark: the per-bag data stages on Ray, and DDP training (issue 10).

Usage: ``python bench/scale.py [--bags 4] [--duration-s 60] [--steps 40] [--work DIR]``

It simulates ``--bags`` worlds once, then runs extract → register → map → label → shard
on them five times, each into its own folder: ``--executor local`` (one process, bag
after bag); Ray with a 1-CPU and with a 2-CPU local cluster that each command starts and
stops (``ray1``, ``ray2``: Ray's start and stop are timed, as a user pays them); and the
same two sizes of cluster started once with ``ray start --head`` and joined by every
command with ``--address`` (``ray1_joined``, ``ray2_joined``: how a fleet runs it, where
a command pays only for connecting and for its job's workers). Every stage is timed as a
subprocess. The five datasets must be byte-identical; the benchmark fails otherwise.
Then it trains DRIFT for ``--steps`` steps on the local dataset with ``--nproc 1``
(2 threads) and ``--nproc 2`` (1 thread each; same global batch), and compares samples/s.

It prints and writes ``bench/out/scale.json``: seconds per stage and mode, the speed-ups
as ratios measured in the same run (goal: Ray 2 workers ≥ 1.7× Ray 1 worker over the
data stages on a 2-core machine, for both kinds of cluster), the machine's own ceiling
(one CPU-bound process alone against two at once, before and after the stages, with the
share of CPU time the hypervisor stole), Ray's fixed cost per command (start and stop,
or join), and a projection for N machines: the per-bag work divides over min(bags, CPUs)
workers, while what the driver does (Ray's start-up or join, the label report, writing
the shards from the bags' parts) stays serial.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import socket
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
MODES = ("local", "ray1", "ray2", "ray1_joined", "ray2_joined")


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


def _params(work: Path, mode: str, bags: int, duration: float, address: str | None = None) -> Path:
    p: dict[str, Any] = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["simulate"].update(worlds=bags, duration_s=duration, out="sim", formats=["mcap"])
    p["bags"] = ["sim/*.mcap"]
    backend, cpus = ("local", None) if mode == "local" else ("ray", int(mode[3]))
    p["executor"] = {"backend": backend, "num_cpus": cpus, "temp_dir": str(work / ".ray")}
    if address is not None:
        p["executor"]["address"] = address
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
    return _snippet_seconds(snippet, env)


def _snippet_seconds(snippet: str, env: dict[str, str]) -> float:
    """Run a Python snippet that prints its own seconds last; return them."""
    done = subprocess.run(
        [sys.executable, "-c", snippet], env=env, capture_output=True, text=True, check=True
    )
    return float(done.stdout.strip().splitlines()[-1])


# the machine's own ceiling: one CPU-bound process alone against two at once (pure Python
# and single-threaded numpy, no I/O); on a VM whose host steals CPU time when both vCPUs
# are busy, two workers cannot reach 2x whatever the code does
_SPIN = """
import time, numpy as np
t = time.perf_counter()
x = 0
for i in range(4_000_000):
    x += i * i
a = np.random.default_rng(0).random((500, 500))
for _ in range(20):
    a = np.sin(a) @ np.ones((500, 500)) * 1e-3
print(time.perf_counter() - t)
"""


def _ceiling(env: dict[str, str], repeats: int = 3) -> dict[str, Any]:
    """Median over ``repeats`` of 2 x (one spin alone) / (two spins at once, wall)."""
    one = {**env, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    ratios, steal = [], []
    for _ in range(repeats):
        alone = _wall([[sys.executable, "-c", _SPIN]], one)
        before = _cpu_ticks()
        pair = _wall([[sys.executable, "-c", _SPIN]] * 2, one)
        steal.append(_steal_share(before, _cpu_ticks()))
        ratios.append(2 * alone / pair)
    return {
        "two_over_one": round(float(sorted(ratios)[len(ratios) // 2]), 3),
        "runs": [round(r, 3) for r in ratios],
        "steal_share_two_busy": [round(x, 3) for x in steal],
    }


def _wall(argvs: list[list[str]], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    procs = [subprocess.Popen(a, env=env, stdout=subprocess.DEVNULL) for a in argvs]
    for p in procs:
        p.wait()
    return time.perf_counter() - t0


def _cpu_ticks() -> list[int]:
    """The machine's CPU time counters (/proc/stat; empty off Linux)."""
    try:
        return [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    except (OSError, ValueError):
        return []


def _steal_share(before: list[int], after: list[int]) -> float | None:
    """Share of CPU time the hypervisor took between two readings (steal is field 8)."""
    if len(before) < 8 or len(after) < 8:
        return None
    d = [b - a for a, b in zip(before, after, strict=False)]
    return d[7] / max(sum(d), 1)


def _join_overhead(address: str, env: dict[str, str]) -> float:
    """Seconds a command pays to join a running cluster and run one task in a fresh job
    worker that imports a stage (nothing else to run)."""
    snippet = (
        "import time, ray; t=time.perf_counter(); "
        f"ray.init(address={address!r}); "
        "f = ray.remote(lambda: __import__('pipeline.io.extract') and 0); "
        "ray.get(f.remote()); ray.shutdown(); print(time.perf_counter()-t)"
    )
    return _snippet_seconds(snippet, env)


class _Head:
    """A ``ray start --head`` cluster of ``cpus`` CPUs for the joined modes, in its own
    process group (stopped by signalling that group, not by a machine-wide ``ray stop``)."""

    def __init__(self, cpus: int, work: Path, env: dict[str, str]) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        # Ray's socket paths must stay short: a temp folder directly under /tmp
        self.tmp = Path(f"/tmp/rayh{os.getpid()}_{cpus}")
        self.proc = subprocess.Popen(
            [str(BIN / "ray"), "start", "--head", "--block", "--num-cpus", str(cpus),
             "--node-ip-address", "127.0.0.1", "--port", str(self.port),
             "--include-dashboard", "false", "--temp-dir", str(self.tmp)],
            env=env, cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        self.address = f"127.0.0.1:{self.port}"
        snippet = f"import ray; ray.init(address={self.address!r}); ray.shutdown()"
        for _ in range(30):  # the head takes a few seconds to listen
            if subprocess.run([sys.executable, "-c", snippet], env=env,
                              capture_output=True).returncode == 0:  # fmt: skip
                return
            time.sleep(1.0)
        self.stop()
        sys.exit(f"bench/scale.py: the {cpus}-CPU Ray head at {self.address} did not start")

    def stop(self) -> None:
        os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
        shutil.rmtree(self.tmp, ignore_errors=True)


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
    steal: dict[str, float | None] = {}
    join_s = float("nan")  # measured on the 1-CPU joined cluster
    ceiling_before = _ceiling(env)
    for mode in MODES:
        head = _Head(int(mode[3]), work, env) if mode.endswith("_joined") else None
        address = head.address if head is not None else None
        params = _params(work, mode, args.bags, args.duration_s, address)
        times[mode], digests[mode] = {}, {}
        ticks = _cpu_ticks()
        try:
            if head is not None and mode == "ray1_joined":
                join_s = _join_overhead(head.address, env)
            for stage in STAGES:
                argv = [dd, *_cmd(stage, mode), "--params", str(params)]
                times[mode][stage] = round(_run(argv, work, env), 2)
        finally:
            if head is not None:
                head.stop()
        for stage, folder in zip(
            STAGES, ("extract", "register", "map", "labels", "dataset"), strict=True
        ):
            digests[mode][stage] = _digest(work / mode / folder)
        steal[mode] = _steal_share(ticks, _cpu_ticks())
        print(f"{mode}: {times[mode]}", flush=True)
    identical = {s: len({digests[m][s] for m in digests}) == 1 for s in STAGES}
    # the extract manifests name the bag's path, the same for every mode: all must agree
    total = {m: round(sum(t.values()), 2) for m, t in times.items()}
    overhead = _ray_overhead(work, env)
    ceiling_after = _ceiling(env)
    # the lower of the two: the speed-ups are then read against the tighter ceiling
    ceiling = min(ceiling_before["two_over_one"], ceiling_after["two_over_one"])

    p = yaml.safe_load(local_params.read_text())
    p["train"]["presets"]["quick"].update(threads=2, val_every=10_000)
    (work / "params_train.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    ddp = {n: _train(work, n, args.steps, env) for n in (1, 2)}

    ray_speedup = total["ray1"] / total["ray2"]
    joined_speedup = total["ray1_joined"] / total["ray2_joined"]
    per_bag = {m: {s: round(times[m][s], 2) for s in STAGES} for m in times}
    # serial part: Ray's start/stop per command, plus what did not shrink from 1 to 2 CPUs
    serial_s = len(STAGES) * overhead
    parallel_s = max(total["ray1"] - serial_s, 0.0)
    projection = {
        str(n): round(serial_s + parallel_s / min(args.bags, 2 * n), 1) for n in (1, 2, 4, 8)
    }
    serial_joined_s = len(STAGES) * join_s
    parallel_joined_s = max(total["ray1_joined"] - serial_joined_s, 0.0)
    projection_joined = {
        str(n): round(serial_joined_s + parallel_joined_s / min(args.bags, 2 * n), 1)
        for n in (1, 2, 4, 8)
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
        "speedup_ray2_over_ray1_joined": round(joined_speedup, 3),
        # where the parallel part is thin: the driver's serial share shows per stage
        "speedup_ray2_over_ray1_per_stage": {
            name: {s: round(times[f"ray1{sfx}"][s] / times[f"ray2{sfx}"][s], 3) for s in STAGES}
            for name, sfx in (("cluster_per_command", ""), ("joined", "_joined"))
        },
        "goal_met_joined": joined_speedup >= GOAL_RAY2_OVER_RAY1,
        # what two CPU-bound processes gain over one on this machine, before and after
        "machine_ceiling_two_over_one": {"before": ceiling_before, "after": ceiling_after},
        "speedup_ray2_over_ray1_of_ceiling": round(ray_speedup / ceiling, 3),
        "speedup_ray2_over_ray1_joined_of_ceiling": round(joined_speedup / ceiling, 3),
        "steal_share": {m: None if v is None else round(v, 3) for m, v in steal.items()},
        "ray_start_stop_s": round(overhead, 2),
        "ray_join_s": round(join_s, 2),
        "projection_machines_2cpu_s": projection,
        "projection_machines_2cpu_joined_s": projection_joined,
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
