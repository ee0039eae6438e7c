"""Probe: do a dataset's detours have a cause that the sample's own cloud shows?

A planner sees the sample cloud, the velocity history and ``goal_local``. A label that
bends away from the straight line to ``goal_local`` where that line is clear of the
cloud's obstacles teaches a detour with no visible cause: the labeller went round
something only the map knows (an unknown cell, when unknown is lethal, or an obstacle
outside the cloud's band). This probe scores each sample of a split with the project's
metrics and reports, per split:

- ``line_hit_share``: the straight line collides (the metric's PCR test);
- ``detour_share``: the label strays more than ``--detour-m`` from the straight line;
- ``unexplained_detour_share``: a detour where the line is clear (share of all samples);
- ``short_share``: labels shorter than ``--short-m`` of arc (the goal lies within reach);
- the label arc length and deviation quartiles, for line hits and line-clear samples.

    python bench/probe_detours.py dataset --split train --out bench/out/detours.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def deviation(traj: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(S,) the largest distance of each (S, M, 2) label's points from its origin-goal segment."""
    g = goal[:, None, :]
    gg = np.maximum((goal * goal).sum(-1), 1e-12)[:, None]
    t = np.clip((traj * g).sum(-1) / gg, 0.0, 1.0)
    foot = t[..., None] * g
    out: np.ndarray = np.linalg.norm(traj - foot, axis=-1).max(axis=1)
    return out


def quartiles(x: np.ndarray) -> list[float] | None:
    return [round(float(q), 3) for q in np.percentile(x, [25, 50, 75])] if len(x) else None


def main() -> None:
    from drift import metrics as M
    from drift.cli import _metrics_cfg

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--split", default="train")
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--detour-m", type=float, default=1.0)
    ap.add_argument("--short-m", type=float, default=14.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    mcfg = _metrics_cfg(args.params)
    goals, trajs, hits = [], [], []
    for part in sorted((args.dataset / args.split).glob("part-*.parquet")):
        t = pq.read_table(part, columns=["goal_local", "traj_gt", "lidar_xyz"])
        g = np.asarray(t.column("goal_local").to_pylist(), dtype=np.float64)
        tr = np.asarray(t.column("traj_gt").to_pylist(), dtype=np.float64).reshape(len(g), -1, 2)
        obst = [
            M.obstacle_band(np.asarray(c, dtype=np.float32).reshape(-1, 3), mcfg)
            for c in t.column("lidar_xyz").to_pylist()
        ]
        hits.append(M.line_collides(g, obst, mcfg, tr.shape[1]))
        goals.append(g)
        trajs.append(tr)
    g = np.concatenate(goals)
    tr = np.concatenate(trajs)
    hit = np.concatenate(hits).astype(bool)
    dev = deviation(tr, g)
    arc = M.path_length(tr)
    detour = dev > args.detour_m
    out = {
        "dataset": str(args.dataset),
        "split": args.split,
        "samples": len(g),
        "detour_m": args.detour_m,
        "line_hit_share": round(float(hit.mean()), 4),
        "detour_share": round(float(detour.mean()), 4),
        "unexplained_detour_share": round(float((detour & ~hit).mean()), 4),
        "detours_unexplained": round(float((detour & ~hit).sum() / max(detour.sum(), 1)), 4),
        "short_share": round(float((arc < args.short_m).mean()), 4),
        "arc_m_quartiles": quartiles(arc),
        "deviation_m_quartiles_line_hits": quartiles(dev[hit]),
        "deviation_m_quartiles_line_clear": quartiles(dev[~hit]),
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
