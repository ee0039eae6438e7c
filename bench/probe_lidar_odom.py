"""Probe: why does KISS-ICP under-read the simulated drives, and what setting fixes it?

Runs ``pipeline.geometry.lidar_odometry.kiss_icp_track`` (what ``drift-data register
--odometry lidar`` runs) over the first ``--scans`` scans of one extracted bag, once per
``--variant``, and scores each track against the simulator's truth with the register
report's own ATE (``pipeline.geometry.trajectory_error.ate``: xy RMSE after an SE(2)
alignment, since the track starts at its own origin), plus the travel ratio (path length
of the track over the truth's at the same stamps; < 1 is an under-read).

A variant is ``key=value`` pairs joined by ``,``:

- ``voxel_m``: KISS-ICP's map voxel (the shipped rule is max range / 100);
- ``max_range_m``: points beyond this are dropped (and, without ``voxel_m``, the voxel
  follows the rule);
- ``ground_m``: drop points lower than this in the base frame (``none``: keep them);
- ``deskew``: ``true`` / ``false``.

Instead of ``--extract``/``--truth``, ``--simulate rate_hz=10,swerves_per_100m=0`` first
simulates one 150 s drive (seed 7, the DAG's 0.4° azimuth step, the given simulator
keys) and extracts it under ``bench/out/``, to ask how the scan rate and the swerves
matter.

Prints one JSON line per variant and writes them all (``--out``)::

    python bench/probe_lidar_odom.py --extract extract/3ae5366a-world_000 \\
        --truth data/sim/truth/world_000.truth.parquet --scans 750 \\
        --variant "" --variant deskew=false --variant voxel_m=0.5 --variant ground_m=0.2
    python bench/probe_lidar_odom.py --simulate rate_hz=10,swerves_per_100m=0 --scans 1500
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _parse(variant: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for part in filter(None, variant.split(",")):
        key, _, value = part.partition("=")
        if key == "deskew":
            out[key] = value.lower() == "true"
        else:
            out[key] = None if value.lower() == "none" else float(value)
    return out


class _FirstScans:
    """An extract folder seen through its first ``n`` scans, points optionally filtered."""

    def __init__(self, folder: Any, n: int, keep: Any) -> None:
        self._folder, self._n, self._keep = folder, n, keep
        self.path = folder.path
        self.scan_stamps = folder.scan_stamps[:n]

    def iter_scans(self, with_time: bool = False) -> Any:
        for scan in self._folder.iter_scans(with_time=with_time):
            if scan.index >= self._n:
                return
            yield self._keep(scan)


def run(folder: Any, truth: dict[str, np.ndarray], scans: int, v: dict[str, Any]) -> dict[str, Any]:
    from dataclasses import replace

    from pipeline.config import from_section, section
    from pipeline.geometry.lidar_odometry import kiss_icp_track
    from pipeline.geometry.register import RegisterConfig, _extrinsic_or_none
    from pipeline.geometry.trajectory_error import ate
    from pipeline.geometry.transforms import transform_points

    # the shipped register section with the robot profile applied: the min range and the
    # base frame that `drift-data register --odometry lidar` uses
    cfg = from_section(RegisterConfig, section("register", None))
    tf_static = folder.tf_static()
    frame = folder.manifest.get("lidar_frame") or next(iter(folder.iter_scans())).frame_id

    def extrinsic(f: str) -> np.ndarray | None:
        return _extrinsic_or_none(tf_static, cfg.base_frame, (cfg.lidar_frame or f).lstrip("/"))

    t_bl = extrinsic(frame)
    t_bl = np.eye(4) if t_bl is None else t_bl
    ground = v.get("ground_m")

    def keep(scan: Any) -> Any:
        if ground is None:
            return scan
        z_base = transform_points(t_bl, np.asarray(scan.xyz, np.float64))[:, 2]
        m = z_base >= ground
        t_off = scan.t_offset[m] if scan.t_offset is not None else None
        return replace(scan, xyz=scan.xyz[m], t_offset=t_off)

    t0 = time.perf_counter()
    track = kiss_icp_track(
        _FirstScans(folder, scans, keep),  # type: ignore[arg-type]
        extrinsic,
        min_range_m=cfg.min_range_m,
        max_range_m=float(v.get("max_range_m") or 100.0),
        voxel_m=v.get("voxel_m"),
        deskew=bool(v.get("deskew", True)),
    )
    seconds = time.perf_counter() - t0
    stamps = track.stamp_ns[:scans]
    pos = track.position[:scans]
    err = ate(stamps, {"lidar": pos}, truth)["lidar"]
    tp = np.stack([truth["x"], truth["y"]], axis=1)
    ref = np.stack([np.interp(stamps, truth["stamp_ns"], tp[:, i]) for i in range(2)], axis=1)
    ok = np.isfinite(pos).all(axis=1)
    travel_est = float(np.linalg.norm(np.diff(pos[ok, :2], axis=0), axis=1).sum())
    travel_ref = float(np.linalg.norm(np.diff(ref[ok], axis=0), axis=1).sum())
    return {
        "variant": v,
        "scans": int(ok.sum()),
        "xy_ate_se2_m": round(err["xy_rmse_se2_aligned_m"], 3),
        "travel_ratio": round(travel_est / max(travel_ref, 1e-9), 3),
        "travel_truth_m": round(travel_ref, 1),
        "voxel_m": track.record["voxel_m"],
        "min_range_m": cfg.min_range_m,
        "seconds": round(seconds, 1),
    }


def _simulated(keys: str) -> tuple[Path, Path]:
    """Simulate and extract one 150 s drive with the simulator ``keys``; its folders."""
    from pipeline.io.extract import ExtractConfig, extract_bag
    from pipeline.sim.api import simulate
    from pipeline.sim.config import SimConfig

    over = {k: float(v) for k, v in (p.split("=") for p in filter(None, keys.split(",")))}
    where = ROOT / "bench" / "out" / f"lidar_odom_{keys.replace('=', '').replace(',', '_')}"
    cfg = SimConfig(seed=7, worlds=1, duration_s=150.0, formats=("mcap",),
                    azimuth_step_deg=0.4, **over)  # type: ignore[arg-type]  # fmt: skip
    bag = next(Path(b) for b in simulate(cfg, where) if str(b).endswith(".mcap"))
    done = extract_bag(bag, where / "extract", ExtractConfig(), force=True)
    return done.out_dir, where / "truth" / f"{bag.stem}.truth.parquet"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--extract", type=Path, help="one bag's extract folder")
    ap.add_argument("--truth", type=Path, help="its <stem>.truth.parquet")
    ap.add_argument("--simulate", help="simulator keys of a drive made here instead")
    ap.add_argument("--scans", type=int, default=750, help="first scans (5 Hz: 750 = 150 s)")
    ap.add_argument("--variant", action="append", default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_lidar_odom.json")
    args = ap.parse_args()
    from pipeline.geometry.trajectory_error import read_truth
    from pipeline.io.extracted import ExtractFolder

    if args.simulate is not None:
        args.extract, args.truth = _simulated(args.simulate)
    elif args.extract is None or args.truth is None:
        ap.error("pass --extract and --truth, or --simulate")
    folder = ExtractFolder(args.extract)
    truth = read_truth(args.truth)
    rows = []
    for variant in args.variant or [""]:
        row = run(folder, truth, args.scans, _parse(variant))
        print(json.dumps(row), flush=True)
        rows.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
