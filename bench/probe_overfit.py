"""Probe: can a planner, built from the shipped params.yaml preset, fit line-hit samples?

Fabricates scenes with a post on the straight line to the goal (the drift tests'
fixture generator), keeps the samples whose straight line collides, trains one planner
on them with the preset's model, loss and data settings, and scores the same samples
with the project's metrics (overfitting is the point: a planner that cannot fit the
detours it was shown cannot learn them from a dataset). Prints and writes JSON.

    python bench/probe_overfit.py --model drift --samples 256 --steps 400
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "drift"))


def main() -> None:
    from conftest import write_dataset  # the drift tests' fabricated scenes
    from probe_fit import override  # the --set syntax (bench/ is the script's folder)

    from drift import metrics as M
    from drift.data import ShardDataset, collate, load_stats
    from drift.models.registry import build_planner
    from drift.train import train_config

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="drift")
    ap.add_argument("--ablate", default=None)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        help="override, e.g. gtgru.self_condition=false or loss.aux_t_power=0 (YAML value)",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_overfit.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    from pipeline.config import load_params

    # with the robot profile applied (its obstacle band reaches train.data)
    params = load_params(ROOT / "params.yaml")
    for item in args.set:
        override(params, args.preset, item)
    cfg = train_config(params["train"], args.preset)
    mcfg = M.MetricsConfig(**params.get("metrics", {}))
    with tempfile.TemporaryDirectory() as tmp:
        root = write_dataset(Path(tmp) / "ds", n_train=int(args.samples * 1.6), seed=args.seed)
        ds = ShardDataset(root, "train", cfg.data)
        rows = [ds[i] for i in range(len(ds))]
        goal = np.stack([r["goal"] for r in rows])
        obst = [M.obstacle_band(r["points"], mcfg) for r in rows]
        hits = M.line_collides(goal, obst, mcfg)
        keep = [r for r, h in zip(rows, hits, strict=True) if h][: args.samples]
        model_cfg = dict(cfg.model)
        if args.model == "drift":
            model_cfg["loss"] = dataclasses.asdict(cfg.loss)
        planner = build_planner(args.model, args.ablate, model_cfg, load_stats(root))
        opt = torch.optim.AdamW(planner.parameters(), lr=args.lr or cfg.lr, weight_decay=0.0)
        stage1 = round(args.steps * cfg.stage1_epochs / max(1, cfg.epochs))
        gen = np.random.default_rng(args.seed)
        t0 = time.perf_counter()
        for step in range(args.steps):
            planner.train()
            pick = gen.choice(len(keep), size=min(cfg.batch_size, len(keep)), replace=False)
            batch = collate([keep[i] for i in pick])
            losses = planner.loss(batch, cfg.loss.stage(1 if step < stage1 else 2))
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            torch.nn.utils.clip_grad_norm_(planner.parameters(), cfg.grad_clip)
            opt.step()
        seconds = time.perf_counter() - t0
        planner.eval()
        full = collate(keep)
        g = torch.Generator().manual_seed(0)
        pred = planner.sample(full, sampler="ddim", steps=10, generator=g).numpy()
        pred2 = planner.sample(full, sampler="ddim", steps=10, generator=g).numpy()
        gt = full["traj"].numpy()
        own = [M.obstacle_band(r["points"], mcfg) for r in keep]
        res = M.evaluate(pred, gt, full["goal"].numpy(), own, mcfg)
    out = {
        "model": args.model,
        "ablate": args.ablate,
        "set": args.set,
        "preset": args.preset,
        "samples": len(keep),
        "steps": args.steps,
        "seconds": round(seconds, 1),
        "samples_per_s": round(args.steps * cfg.batch_size / seconds, 1),
        "PCR_line_hits": res["PCR"],
        "ISR": res["ISR"],
        "FDE": res["FDE"],
        "plan_spread_m": float(np.linalg.norm(pred - pred2, axis=-1).mean()),
    }
    print(json.dumps(out))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
