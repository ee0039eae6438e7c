"""Probe: what loop closure does to one registered bag, without registering it again.

Reads a bag's extract folder and the poses that ``drift-data register`` wrote for it
(the sequential scan-to-local-map pass), collects the loop keyframes from the scans ICP
accepted, checks every candidate revisit with ICP, solves the pose graph
(:mod:`pipeline.geometry.loop_closure`) and reports, against the simulator's truth:

- the planar ATE of the poses before and after;
- every candidate's ICP fitness, RMSE and shift, accepted or not, as quantiles;
- the loops kept by the graph.

``--set key=value`` overrides a ``register.loops`` field (YAML value). Keyframes are
cached beside ``--out`` per bag and keyframe settings, so trying thresholds is quick.
Prints one JSON line and writes it (``--out``).

    python bench/probe_loops.py --extract extract/340249e5-world_000 \\
        --register register/340249e5-world_000 --truth data/sim/truth
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from pipeline.geometry import loop_closure as LC
    from pipeline.geometry.deskew import Deskewer
    from pipeline.geometry.poses import read_poses
    from pipeline.geometry.register import SOURCE_ICP
    from pipeline.geometry.trajectory_error import ate, find_truth, read_truth
    from pipeline.geometry.transforms import se3, se3_compose
    from pipeline.io.extracted import ExtractFolder

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--extract", type=Path, required=True)
    ap.add_argument("--register", type=Path, required=True)
    ap.add_argument("--truth", type=Path, required=True, help="folder of *.truth.parquet")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_loops.json")
    args = ap.parse_args()
    over = {}
    for item in args.set:
        key, value = item.split("=", 1)
        over[key] = yaml.safe_load(value)
        if isinstance(over[key], list):
            over[key] = tuple(over[key])
    cfg = dataclasses.replace(LC.LoopConfig(enabled=True), **over)

    folder = ExtractFolder(args.extract)
    track = read_poses(args.register / "poses.parquet")
    report = json.loads((args.register / "report.json").read_text())
    extrinsics = {k: np.asarray(v) for k, v in report["extrinsics"].items()}
    kf_keys = ("keyframe_dist_m", "keyframe_angle_deg", "voxel_m", "max_range_m")
    tag = hashlib.sha256(
        json.dumps([str(args.register.resolve())] + [getattr(cfg, k) for k in kf_keys]).encode()
    ).hexdigest()[:12]
    cache = args.out.parent / f"probe_loops_kf_{tag}.pkl"
    started = time.perf_counter()
    if cache.is_file():
        kf = pickle.loads(cache.read_bytes())
        kf.cfg = cfg
    else:
        kf = LC.Keyframes(cfg)
        deskewer = Deskewer.from_odom(folder.odom())
        for scan in folder.iter_scans(with_time=True):
            i = scan.index
            if track.source[i] != SOURCE_ICP:
                continue
            t_bl = extrinsics[(scan.frame_id or "").lstrip("/")]
            xyz = deskewer.apply(scan.xyz, scan.t_offset, scan.stamp_ns, t_bl)
            pose = se3_compose(se3(track.position[i], track.quat[i]), t_bl)
            kf.offer(i, int(track.stamp_ns[i]), pose, xyz)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cache.write_bytes(pickle.dumps(kf))
    kf_s = time.perf_counter() - started

    # every candidate, accepted or not (the same ICP as close_loops, thresholds off)
    loose = dataclasses.replace(cfg, min_fitness=0.0, max_rmse_m=1e9, max_correction_m=1e9)
    kf_loose = dataclasses.replace(kf, cfg=loose)
    cands = LC._candidates(kf)
    t0 = time.perf_counter()
    tried = [c for i, j in cands if (c := LC._check_loop(kf_loose, i, j, args.threads))]
    check_s = time.perf_counter() - t0
    corr, loops = LC.close_loops(kf, threads=args.threads)

    stamps = track.stamp_ns
    ok = np.isfinite(track.position).all(axis=1)
    new_pos, _ = LC.apply_corrections(
        stamps[ok], track.position[ok], track.quat[ok], np.asarray(kf.stamp_ns), corr
    )
    truth_path = find_truth(args.truth, str(folder.manifest.get("source", "")))
    scores = {}
    if truth_path is not None:
        scores = ate(stamps[ok], {"before": track.position[ok], "after": new_pos},
                     read_truth(truth_path))  # fmt: skip

    def q(key: str) -> list[float]:
        v = np.array([c[key] for c in tried]) if tried else np.zeros(1)
        return [round(float(x), 3) for x in np.quantile(v, [0.1, 0.25, 0.5, 0.75, 0.9])]

    out: dict[str, Any] = {
        "bag": folder.bag_id,
        "config": {k: v for k, v in dataclasses.asdict(cfg).items() if k != "enabled"},
        "keyframes": len(kf.pose),
        "keyframe_s": round(kf_s, 1),
        "candidates": len(cands),
        "icp_converged": len(tried),
        "check_s": round(check_s, 1),
        "candidate_quantiles_10_25_50_75_90": {
            "fitness": q("fitness"),
            "rmse_m": q("rmse_m"),
            "shift_m": q("shift_m"),
        },
        "loops": loops,
        "xy_ate_m": {k: round(v["xy_rmse_m"], 3) for k, v in scores.items()},
        "xy_ate_se2_aligned_m": {
            k: round(v["xy_rmse_se2_aligned_m"], 3) for k, v in scores.items()
        },
    }
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
