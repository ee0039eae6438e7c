"""Probe: does collision refinement (drift.refine) make a trained DRIFT checkpoint steer?

Plans the validation part of the train split (rows held out from training by sample-id
hash; settings are chosen here, never on test) with each refinement setting of a small
grid, and scores them with the project's metrics: PCR, PCR where the straight line
collides, FDE, ISR, Jerk. ``--split test`` scores the chosen setting on test once.
Prints a table and writes JSON.

    python bench/probe_guidance.py --ckpt runs/drift --shards dataset
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from torch.utils.data import Subset

    from drift import metrics as M
    from drift.data import ShardDataset
    from drift.evaluate import EvalConfig, data_config_for, predict
    from drift.models.reference import Refined, StraightLine
    from drift.models.registry import planner_from_checkpoint
    from drift.refine import RefineConfig

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ckpt", type=Path, default=ROOT / "runs" / "drift")
    ap.add_argument("--shards", type=Path, default=ROOT / "dataset")
    ap.add_argument("--split", default="val", help="val (train's hold-out), test or challenge")
    ap.add_argument("--max-samples", type=int, default=400)
    ap.add_argument("--scales", default="0,1,3,10")
    ap.add_argument("--radius", type=float, default=0.5)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--smooth", type=float, default=0.03)
    ap.add_argument(
        "--offsets", default="0,-1,1,-2,2,-4,4", help="sideways bends (m), comma-separated"
    )
    ap.add_argument("--select-deviation", type=float, default=0.01)
    ap.add_argument(
        "--line",
        action="store_true",
        help="refine the straight line to the goal instead of the checkpoint's plan "
        "(how much of the result is the refinement's alone)",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_guidance.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from pipeline.config import load_params

    # with the robot profile applied (its obstacle band reaches train.data)
    params = load_params(ROOT / "params.yaml")
    mcfg = M.MetricsConfig(**params.get("metrics", {}))
    planner, meta = planner_from_checkpoint(args.ckpt, torch.device("cpu"))
    dcfg = data_config_for(meta, mcfg)
    if args.split == "val":
        dcfg = dataclasses.replace(dcfg, augment=False)
        ds = ShardDataset(args.shards, "train", dcfg, part="val")
    else:
        ds = ShardDataset(args.shards, args.split, dcfg)
    keep = sorted({int(i) for i in np.linspace(0, len(ds) - 1, min(args.max_samples, len(ds)))})
    sub = Subset(ds, keep)
    names = EvalConfig.__annotations__
    ecfg = EvalConfig(
        **{k: v for k, v in params["eval"].items() if k in names and k != "refinement"}
    )
    base = StraightLine() if args.line else planner
    rows = []
    for scale in [float(v) for v in args.scales.split(",")]:
        rcfg = RefineConfig(
            scale=scale,
            radius_m=args.radius,
            iterations=args.iterations,
            smooth=args.smooth,
            offsets_m=tuple(float(o) for o in args.offsets.split(",")),
            select_deviation=args.select_deviation,
        )
        planned = Refined(base, rcfg)
        t0 = time.perf_counter()
        res = predict(planned, sub, ecfg, torch.device("cpu"))
        secs = time.perf_counter() - t0
        values = M.per_sample(res["pred"], res["gt"], res["goal"], res["obst"], mcfg)
        summ = M.summarize(values, mcfg)
        summ.update(M.against_straight_line(values["collided"], res["goal"], res["obst"], mcfg, 16))
        row = {
            "scale": scale,
            "radius_m": args.radius,
            "iterations": args.iterations,
            "smooth": args.smooth,
            "offsets_m": args.offsets,
            "select_deviation": args.select_deviation,
            "n": summ["n"],
            "PCR": summ["PCR"],
            "PCR_line_hits": summ["PCR_line_hits"],
            "PCR_line_clear": summ["PCR_line_clear"],
            "line_PCR": summ["line_PCR"],
            "FDE": summ["FDE"],
            "ISR": summ["ISR"],
            "Jerk": summ["Jerk"],
            "plan_s_per_row": secs / summ["n"],
        }
        rows.append(row)
        print(
            f"scale {scale:5.2f}: PCR {row['PCR']:5.1f}  line-hits "
            f"{row['PCR_line_hits']:5.1f}  clear {row['PCR_line_clear']:5.1f}  FDE "
            f"{row['FDE']:.3f}  ISR {row['ISR']:5.1f}  Jerk {row['Jerk']:6.2f}  "
            f"{1000 * row['plan_s_per_row']:.0f} ms/row",
            flush=True,
        )
    what = "straight line" if args.line else str(args.ckpt)
    out = {"ckpt": what, "split": args.split, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
