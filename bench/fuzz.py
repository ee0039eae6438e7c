"""Fuzzing every reader: mutated logs through ``drift-data extract`` (issue 11).

Usage: ``python bench/fuzz.py [--mutations 10000] [--seed 0] [--work DIR]``

Seeds: a 1 s simulated drive in every format the simulator writes (ROS1 .bag, ROS2
sqlite3 folder, ROS2 mcap folder, standalone .mcap) and small real logs (the Ouster
packet bag, the SICK bag, the Nebula VLP-16 sqlite3 bag, the ROS1 fixtures stored lz4
and bz2, a split ROS2 mcap bag). Each mutation copies one seed and damages one of its
files:

- ``truncate``: cut at a random offset;
- ``bitflip``: flip 1-16 random bits;
- ``zero``: zero a random block (1 B - 4 KiB);
- ``repeat``: copy a random block over another place;
- ``drop``: remove a random block (what follows moves up);
- ``header``: overwrite 1-8 bytes at a random place in the first 4 KiB (the headers,
  record lengths and chunk indexes live there) with random or extreme values;
- ``yaml`` (ROS2 folders): delete a line of metadata.yaml, or change a number in it.

Each mutated log is extracted in a forked child (imports already loaded) with a limit
of 10 s of CPU time (120 s of wall time for a child that blocks). A run passes when it
succeeds or fails with a ``PipelineError`` (a one-line message and a documented exit
code); it fails on any other exception (a traceback), a hang, or a peak RSS above the
child's start plus 2 x the log's size + 200 MB.

Prints and writes ``bench/out/fuzz.json``: counts per seed and mutation kind (ok,
clean error by exit code, traceback, hang, memory), and the first failures' details.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import resource
import shutil
import sys
import time
import traceback
import warnings
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
REAL = ROOT / ".." / "shared" / "data" / "real"
KINDS = ("truncate", "bitflip", "zero", "repeat", "drop", "header", "yaml")
LIMIT_S = 10.0  # CPU seconds
WALL_LIMIT_S = 120.0
MB = 1 << 20


def _seeds(work: Path) -> dict[str, Path]:
    from pipeline.sim.api import SimConfig, simulate

    sim = work / "sim"
    cfg = SimConfig(seed=5, worlds=1, duration_s=1.0, rate_hz=5.0, azimuth_step_deg=0.4)
    simulate(cfg, sim)
    seeds = {
        "sim_ros1_bag": sim / "world_000.bag",
        "sim_ros2_sqlite3": sim / "world_000_ros2_sqlite3",
        "sim_ros2_mcap": sim / "world_000_ros2_mcap",
        "sim_mcap": sim / "world_000.mcap",
        "real_ouster_packets_bag": REAL / "ouster-sdk-bag" / "512x10_raw.bag",
        "real_sick_bag": REAL / "sick_scan_xd-rms-lms" / "rms_1xxx_lms_1xx_movement_off.bag",
        "real_nebula_sqlite3": REAL / "nebula-vlp16",
        "real_ros1_lz4": REAL / "rosbagjs-fixtures" / "example-lz4.bag",
        "real_ros1_bz2": REAL / "rosbagjs-fixtures" / "example-bz2.bag",
        "real_ros2_mcap_split": REAL / "rosbag2-tests" / "wbag_mcap_split",
    }
    return {k: v for k, v in seeds.items() if v.exists()}


def _files(seed: Path) -> list[Path]:
    if seed.is_file():
        return [seed]
    return sorted(p for p in seed.iterdir() if p.is_file())


def _mutate(data: bytes, kind: str, rng: random.Random) -> bytes:
    n = len(data)
    if n == 0:
        return data
    b = bytearray(data)
    if kind == "truncate":
        return bytes(b[: rng.randrange(n)])
    if kind == "bitflip":
        for _ in range(rng.randint(1, 16)):
            i = rng.randrange(n)
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    size = min(n, rng.randint(1, 4096))
    at = rng.randrange(n - size + 1)
    if kind == "zero":
        b[at : at + size] = bytes(size)
        return bytes(b)
    if kind == "repeat":
        src = rng.randrange(n - size + 1)
        b[at : at + size] = b[src : src + size]
        return bytes(b)
    if kind == "drop":
        return bytes(b[:at] + b[at + size :])
    if kind == "header":
        k = rng.randint(1, 8)
        i = rng.randrange(max(1, min(n, 4096) - k + 1))
        value = rng.choice(
            [bytes([0xFF] * k), bytes(k), os.urandom(k), (2**31).to_bytes(8, "little")[:k]]
        )
        b[i : i + k] = value
        return bytes(b)
    raise ValueError(kind)


def _mutate_yaml(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    if not lines:
        return text
    if rng.random() < 0.5:
        del lines[rng.randrange(len(lines))]
    else:
        import re

        nums = [i for i, ln in enumerate(lines) if re.search(r"\d", ln)]
        if nums:
            i = rng.choice(nums)
            lines[i] = re.sub(r"\d+", str(rng.choice([0, 1, -1, 2**31, 10**18])), lines[i], count=1)
    return "\n".join(lines) + "\n"


def _make_case(seed: Path, kind: str, rng: random.Random, dst: Path) -> tuple[Path, int, str]:
    """Copy ``seed`` to ``dst`` and damage one file; returns (log path, bytes, what)."""
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    target = dst / seed.name
    if seed.is_file():
        shutil.copyfile(seed, target)
    else:
        shutil.copytree(seed, target)
        for p in target.rglob("*"):
            p.chmod(0o644 if p.is_file() else 0o755)
    files = _files(target)
    yamls = [p for p in files if p.name == "metadata.yaml"]
    if kind == "yaml":
        if not yamls:
            kind = "bitflip"
        else:
            p = yamls[0]
            p.write_text(_mutate_yaml(p.read_text(), rng))
            return target, sum(f.stat().st_size for f in files), f"{kind}:{p.name}"
    data_files = [p for p in files if p.name != "metadata.yaml"] or files
    p = rng.choice(data_files)
    p.write_bytes(_mutate(p.read_bytes(), kind, rng))
    return target, sum(f.stat().st_size for f in _files(target)), f"{kind}:{p.name}"


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait(conn: Any, pid: int) -> bool:
    """Whether the child answered before it used ``LIMIT_S`` of CPU (a busy loop) or
    ``WALL_LIMIT_S`` of wall time (blocked). CPU time, not wall time, is the budget, so
    that a loaded machine does not count a slow run as a hang."""
    start = time.monotonic()
    while not conn.poll(0.2):
        if _cpu_s(pid) > LIMIT_S or time.monotonic() - start > WALL_LIMIT_S:
            return bool(conn.poll(0))
    return True


def _child(log: str, out: str, conn: Any) -> None:
    from pipeline.errors import PipelineError
    from pipeline.io.extract import ExtractConfig, extract_bag
    from schemas import SchemaVersionError

    # a numpy RuntimeWarning is a line on the user's stderr beside (or instead of) the
    # one-line error: it counts as a failure here, with its traceback
    warnings.simplefilter("error", RuntimeWarning)
    start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    try:
        extract_bag(Path(log), Path(out), ExtractConfig(), force=True)
        result: dict[str, Any] = {"status": "ok"}
    except PipelineError as err:
        result = {"status": "error", "code": int(err.code), "message": str(err)[:300]}
    except SchemaVersionError as err:
        result = {"status": "error", "code": 7, "message": str(err)[:300]}
    except BaseException:
        result = {"status": "traceback", "trace": traceback.format_exc(limit=6)[-1500:]}
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result["rss_growth_mb"] = (peak - start) / 1024.0
    conn.send(result)


def _write(
    out: Path,
    done: int,
    args: argparse.Namespace,
    t0: float,
    counts: dict[str, Counter[str]],
    failures: list[dict[str, Any]],
    *,
    partial: bool,
) -> dict[str, Any]:
    """The results so far, written to ``out`` (every 500 mutations and at the end)."""
    result = {
        "mutations": done,
        "mutations_asked": args.mutations,
        "partial": partial,
        "seed": args.seed,
        "seconds": round(time.perf_counter() - t0, 1),
        "limits": {"cpu_s": LIMIT_S, "wall_s": WALL_LIMIT_S, "rss_growth_mb": "2 x log size + 200"},
        "totals": dict(counts["_all"]),
        "failed": sum(counts["_all"][s] for s in ("traceback", "hang", "memory", "crash")),
        "per_seed_and_kind": {k: dict(v) for k, v in sorted(counts.items()) if k != "_all"},
        "failures": failures,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mutations", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/drift_fuzz"))
    ap.add_argument("--out", type=Path, default=OUT / "fuzz.json")
    ap.add_argument("--only", nargs="*", default=None, help="Only these seeds.")
    ap.add_argument("--keep-failures", action="store_true", help="Copy failing logs aside.")
    args = ap.parse_args()
    os.environ["DRIFT_NO_PROGRESS"] = "1"
    work: Path = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    seeds = _seeds(work)
    # the extractor's imports, loaded once before forking
    import pipeline.io.extract  # noqa: F401

    ctx = mp.get_context("fork")
    rng = random.Random(args.seed)
    counts: dict[str, Counter[str]] = defaultdict(Counter)
    failures: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    names = sorted(n for n in seeds if not args.only or n in args.only)
    for i in range(args.mutations):
        name = names[i % len(names)]
        kind = KINDS[(i // len(names)) % len(KINDS)]
        log, size, what = _make_case(seeds[name], kind, rng, work / "case")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(str(log), str(work / "out"), child))
        proc.start()
        got = _wait(parent, proc.pid)
        res: dict[str, Any] = parent.recv() if got else {"status": "hang"}
        proc.join(1.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
        if got and res["status"] != "traceback" and proc.exitcode not in (0, None):
            res = {"status": "crash", "exitcode": proc.exitcode}
        if res.get("rss_growth_mb", 0.0) > 2 * size / MB + 200:
            res["status"] = "memory"
        status = res["status"] if res["status"] != "error" else f"error_{res['code']}"
        counts[f"{name}/{kind}"][status] += 1
        counts["_all"][status] += 1
        if res["status"] in ("traceback", "hang", "memory", "crash") and len(failures) < 50:
            failures.append({"seed": name, "mutation": what, "case": i, **res})
            if args.keep_failures:  # the damaged log, to replay it
                shutil.copytree(work / "case", work / "failures" / f"{i:05d}-{name}")
        if (i + 1) % 500 == 0:
            print(f"{i + 1} mutations, {dict(counts['_all'])}", flush=True)
            _write(args.out, i + 1, args, t0, counts, failures, partial=True)
        shutil.rmtree(work / "out", ignore_errors=True)
    result = _write(args.out, args.mutations, args, t0, counts, failures, partial=False)
    bad = int(result["failed"])
    brief = {k: v for k, v in result.items() if k != "per_seed_and_kind"}
    print(json.dumps(brief, indent=2)[:4000])
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
