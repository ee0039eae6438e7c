"""Benchmark ``drift-data extract`` against raw message iteration of the same bag.

Usage: ``python bench/extract.py [--sizes-mb 50 500] [--source auto|sim|synthetic]``

For each size it builds (once, cached under ``bench/out/``) a standalone .mcap of
at least that many MB, then runs in separate subprocesses

* raw: mcap's streaming reader over every message, no deserialization (the limit);
* extract: ``drift-data extract BAG --force`` (hash, decode, write Parquet).

It reports MB/s of both, their ratio (goal >= 0.6) and the peak RSS of each
subprocess (goal: flat in bag size, <= 400 MB), prints them and writes
``bench/out/extract.json``. Bags come from the simulator (``pipeline.sim.api``)
when it is available, else from a synthetic VLP-16-sized drive written here.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
NS = 1_000_000_000
VLP16_POINTS = 16 * 1800  # 16 rings, 0.2 deg azimuth steps
GOAL_RATIO = 0.6
GOAL_RSS_MB = 400.0
SIM_MARGIN = 1.1

RAW_SNIPPET = """
import sys
from mcap.records import Message
from mcap.stream_reader import StreamReader
n = 0
with open(sys.argv[1], "rb") as fh:
    for rec in StreamReader(fh).records:
        if isinstance(rec, Message):
            n += 1
print(n)
"""


LIB_SNIPPET = """
import sys, time
from pathlib import Path
from pipeline.io.extract import ExtractConfig, extract_bag
t0 = time.perf_counter()
extract_bag(Path(sys.argv[1]), Path(sys.argv[2]), ExtractConfig(), force=True)
print(time.perf_counter() - t0)
"""


def _run(cmd: list[str]) -> tuple[float, float, str]:
    """Run ``cmd``; return wall seconds, peak RSS in MB and stdout."""
    env = {**os.environ, "DRIFT_NO_PROGRESS": "1"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    out = proc.stdout.read().decode() if proc.stdout else ""
    err = proc.stderr.read().decode() if proc.stderr else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {err.strip()}")
    return wall, usage.ru_maxrss / 1024.0, out  # ru_maxrss is KiB on Linux


def _odometry(t: dict[str, type], header: object, x: float) -> object:
    v3, cov = t["geometry_msgs/msg/Vector3"], np.zeros(36)
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    twist = t["geometry_msgs/msg/Twist"](
        linear=v3(x=1.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)
    )
    return t["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
    )


def _synthetic(path: Path, size_mb: float) -> None:
    """A drive with VLP-16-sized clouds (x y z intensity ring time, 22-byte points)."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    rng = np.random.default_rng(0)
    fields = [
        t["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1)
        for n, o, d in (
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("intensity", 12, 7),
            ("ring", 16, 4),
            ("time", 18, 7),
        )
    ]
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "i", "ring", "time"],
            "formats": ["<f4"] * 4 + ["<u2", "<f4"],
            "offsets": [0, 4, 8, 12, 16, 18],
            "itemsize": 22,
        }
    )
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="drift-bench")
        chans = {}
        for topic, typ in (
            ("/velodyne_points", "sensor_msgs/msg/PointCloud2"),
            ("/odometry/filtered", "nav_msgs/msg/Odometry"),
        ):
            text, _ = ts.generate_msgdef(typ, ros_version=2)
            sid = w.register_schema(typ, "ros2msg", text.encode())
            chans[topic] = w.register_channel(topic, "cdr", sid)
        k = 0
        while fh.tell() < size_mb * 1e6:
            stamp = k * NS // 10
            pts = np.zeros(VLP16_POINTS, dtype=dt)
            r = rng.uniform(1, 60, VLP16_POINTS).astype(np.float32)
            az = np.linspace(0, 2 * np.pi, VLP16_POINTS, dtype=np.float32)
            pts["x"], pts["y"] = r * np.cos(az), r * np.sin(az)
            pts["z"] = rng.normal(0, 1, VLP16_POINTS)
            pts["i"] = rng.uniform(0, 255, VLP16_POINTS)
            pts["ring"] = np.tile(np.arange(16, dtype=np.uint16), VLP16_POINTS // 16)
            pts["time"] = np.linspace(0, 0.1, VLP16_POINTS, dtype=np.float32)
            hdr = t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS),
                frame_id="velodyne",
            )
            pc = t["sensor_msgs/msg/PointCloud2"](
                header=hdr,
                height=1,
                width=VLP16_POINTS,
                fields=fields,
                is_bigendian=False,
                point_step=22,
                row_step=22 * VLP16_POINTS,
                data=np.frombuffer(pts.tobytes(), np.uint8),
                is_dense=True,
            )
            raw = bytes(ts.serialize_cdr(pc, "sensor_msgs/msg/PointCloud2"))
            w.add_message(chans["/velodyne_points"], log_time=stamp, publish_time=stamp, data=raw)
            for j in range(5):
                s = stamp + j * NS // 50
                h = t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](sec=s // NS, nanosec=s % NS),
                    frame_id="odom",
                )
                o = _odometry(t, h, s / NS)
                w.add_message(chans["/odometry/filtered"], log_time=s, publish_time=s,
                              data=bytes(ts.serialize_cdr(o, "nav_msgs/msg/Odometry")))  # fmt: skip
            k += 1
        w.finish()
    tmp.replace(path)


def _simulated(path: Path, size_mb: float) -> bool:
    try:
        from pipeline.sim.api import SimConfig, simulate
    except ImportError:
        return False

    def one(duration_s: float, where: Path) -> Path:
        cfg = SimConfig(seed=1, worlds=1, duration_s=duration_s, formats=("mcap",))
        bags = simulate(cfg, where)
        return next(Path(b) for b in bags if Path(b).suffix == ".mcap" and Path(b).is_file())

    probe_s = 2.0
    per_s = one(probe_s, OUT / "sim_probe").stat().st_size / 1e6 / probe_s
    # a little over the target, so the bag is at least size_mb after the probe's estimate
    mcap = one(SIM_MARGIN * size_mb / per_s, OUT / f"sim_{int(size_mb)}")
    mcap.replace(path)
    return True


def make_bag(size_mb: float, source: str) -> tuple[Path, str]:
    """The cached bench bag of at least ``size_mb`` MB and where it came from."""
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / ".gitignore").write_text("*\n")  # cached bags are large: never commit them
    for kind in ("sim", "synthetic"):
        path = OUT / f"bench_{kind}_{int(size_mb)}mb.mcap"
        if path.is_file() and source in ("auto", kind):
            return path, kind
    if source in ("auto", "sim") and _simulated(OUT / f"bench_sim_{int(size_mb)}mb.mcap", size_mb):
        return OUT / f"bench_sim_{int(size_mb)}mb.mcap", "sim"
    if source == "sim":
        raise SystemExit("pipeline.sim.api is not available; use --source synthetic")
    path = OUT / f"bench_synthetic_{int(size_mb)}mb.mcap"
    _synthetic(path, size_mb)
    return path, "synthetic"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes-mb", type=float, nargs="+", default=[50.0, 500.0])
    ap.add_argument("--source", choices=["auto", "sim", "synthetic"], default="auto")
    ap.add_argument("--make-only", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.make_only is not None:
        bag, kind = make_bag(args.make_only, args.source)
        print(f"{kind} {bag}")
        return
    results = []
    for size in args.sizes_mb:
        # Bags are made in a child process: Linux keeps a forked child's pre-exec RSS in
        # ru_maxrss, so a parent grown by simulation would inflate every later measurement.
        _, _, made = _run(
            [sys.executable, __file__, "--make-only", str(size), "--source", args.source]
        )
        kind, bag_path = made.strip().splitlines()[-1].split(" ", 1)
        bag = Path(bag_path)
        mb = bag.stat().st_size / 1e6
        raw_s, raw_rss, _ = _run([sys.executable, "-c", RAW_SNIPPET, str(bag)])
        cli = str(Path(sys.executable).with_name("drift-data"))
        ext_s, ext_rss, _ = _run(
            [cli, "extract", str(bag), "--out", str(OUT / "extract"), "--force"]
        )
        # the same extraction without the CLI's start-up (it imports every pipeline layer)
        _, lib_rss, lib_out = _run(
            [sys.executable, "-c", LIB_SNIPPET, str(bag), str(OUT / "extract")]
        )
        lib_s = float(lib_out.strip().splitlines()[-1])
        row = {
            "bag": bag.name,
            "source": kind,
            "size_mb": round(mb, 1),
            "raw_mb_s": round(mb / raw_s, 1),
            "extract_mb_s": round(mb / ext_s, 1),
            "ratio": round(raw_s / ext_s, 3),
            "raw_peak_rss_mb": round(raw_rss, 1),
            "extract_peak_rss_mb": round(ext_rss, 1),
            "extract_s": round(ext_s, 2),
            "extract_core_s": round(lib_s, 2),
            "extract_core_mb_s": round(mb / lib_s, 1),
            "ratio_core": round(raw_s / lib_s, 3),
            "extract_core_peak_rss_mb": round(lib_rss, 1),
            "raw_s": round(raw_s, 2),
        }
        results.append(row)
        print(
            f"{row['bag']} ({kind}, {row['size_mb']} MB): raw {row['raw_mb_s']} MB/s, extract "
            f"{row['extract_mb_s']} MB/s, ratio {row['ratio']} (goal >= {GOAL_RATIO}); peak RSS "
            f"raw {row['raw_peak_rss_mb']} MB, extract {row['extract_peak_rss_mb']} MB "
            f"(goal <= {GOAL_RSS_MB}); without CLI start-up: {row['extract_core_mb_s']} MB/s, "
            f"ratio {row['ratio_core']}, peak RSS {row['extract_core_peak_rss_mb']} MB"
        )
    summary = {
        "results": results,
        "goals": {"ratio": GOAL_RATIO, "peak_rss_mb": GOAL_RSS_MB},
        "cpu_count": os.cpu_count(),
    }
    (OUT / "extract.json").write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
