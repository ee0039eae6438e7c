"""Probe: does the encoder's node set cover the obstacles a plan runs into?

For each node-selection setting, the share of line-hit samples (the straight line to the
goal collides) whose first hit lies within 0.5 m of a node: ``encoder_visibility``, as
``drift eval`` computes it, but without a trained model (node positions do not depend on
weights). Use it to size ``ssp.max_nodes`` / ``pillar_m`` before training.

    python bench/probe_visibility.py dataset --split test --limit 600
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

SETTINGS: list[dict[str, object]] = [
    {"selection": "nearest", "obstacle_first": True, "max_nodes": 128},
    {"selection": "pillars", "max_nodes": 128, "pillar_m": 0.4},
    {"selection": "pillars", "max_nodes": 256, "pillar_m": 0.4},
    {"selection": "pillars", "max_nodes": 256, "pillar_m": 0.6},
    {"selection": "pillars", "max_nodes": 384, "pillar_m": 0.4},
]


def main() -> None:
    from drift import metrics as M
    from drift.data import DataConfig, ShardDataset, collate
    from drift.evaluate import encoder_visibility, first_line_hits
    from drift.models.ssp import SSPConfig, SSPEncoder

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("shards", type=Path)
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=600)
    ap.add_argument("--max-points", type=int, default=4096)
    ap.add_argument("--out", type=Path, default=Path("bench/out/probe_visibility.json"))
    args = ap.parse_args()
    mcfg = M.MetricsConfig()
    ds = ShardDataset(
        args.shards, args.split, DataConfig(max_points=args.max_points, max_obstacles=None)
    )
    idx = sorted({int(i) for i in np.linspace(0, len(ds) - 1, min(args.limit, len(ds))).round()})
    rows = [ds[i] for i in idx]
    goal = np.stack([r["goal"] for r in rows])
    hits = first_line_hits(goal, [r["obstacles"] for r in rows], mcfg, 16)
    line_hit = [h is not None for h in hits]
    dist = [float(np.linalg.norm(h)) for h in hits if h is not None]
    results = []
    for setting in SETTINGS:
        enc = SSPEncoder(SSPConfig(**setting))  # type: ignore[arg-type]
        nodes: list[np.ndarray | None] = []
        reach: list[float] = []
        t0 = time.perf_counter()
        for k in range(0, len(rows), 64):
            batch = collate(rows[k : k + 64])
            with torch.no_grad():
                cent, _, mask = enc.nodes(batch)
            for c, m in zip(cent.numpy(), mask.numpy(), strict=True):
                xy = c[m, :2]
                nodes.append(xy)
                reach.append(float(np.linalg.norm(xy, axis=1).max()) if len(xy) else 0.0)
        seconds = time.perf_counter() - t0
        vis = encoder_visibility(hits, nodes, 0.5)
        results.append(
            {
                **setting,
                "encoder_visibility": vis,
                "node_reach_m_median": float(np.median(reach)),
                "seconds_per_sample": seconds / len(rows),
            }
        )
        print(json.dumps(results[-1]), flush=True)
    out = {
        "shards": str(args.shards),
        "split": args.split,
        "samples": len(rows),
        "line_hit_samples": int(sum(line_hit)),
        "first_hit_distance_m": {
            "median": float(np.median(dist)) if dist else None,
            "p75": float(np.percentile(dist, 75)) if dist else None,
        },
        "settings": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "settings"}))


if __name__ == "__main__":
    main()
