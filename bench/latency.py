"""Plan latency vs quality of a checkpoint: DDPM (all steps) and DDIM 5/10/20 at batch 1.

Usage::

    python bench/latency.py runs/drift dataset [--split test] [--threads 1]
        [--out bench/out/latency.json]

For every sampler setting it reports the median wall-clock seconds of one batch-1 plan
(encoder + all denoising steps) on ``--threads`` CPU threads, and the FDE / ISR / PCR of
the same setting over the split (scored by :mod:`drift.metrics`). It also measures
training throughput (samples/s) for a few optimizer steps at the checkpoint's batch size.
Results are printed and written to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from drift import metrics as M
from drift.data import ShardDataset, batch_to, collate, collate_with_ids, load_stats
from drift.evaluate import EvalConfig, data_config_for, measure_latency, predict
from drift.models.registry import build_planner, planner_from_checkpoint
from drift.train import train_config

SETTINGS: list[tuple[str, int | None]] = [("ddpm", None), ("ddim", 5), ("ddim", 10), ("ddim", 20)]
GOAL_S = 0.03
GOAL_FDE_LOSS = 0.10


def throughput(ckpt: Path, shards: Path, steps: int, threads: int) -> dict[str, Any]:
    """Samples/s of training steps (forward + backward + AdamW) with a fresh model."""
    meta = json.loads((ckpt / "config.json").read_text())
    cfg = train_config({**meta["train_config"], "presets": {}}, "quick")
    torch.set_num_threads(threads)
    ds = ShardDataset(shards, "train", cfg.data, part="train")
    loader = DataLoader(
        ds,
        batch_size=cfg.batch_size,
        shuffle=True,
        collate_fn=collate,
        generator=torch.Generator().manual_seed(0),
        drop_last=True,
    )
    model_cfg = dict(meta["model_config"])
    planner = build_planner(meta["model"], meta.get("ablate"), model_cfg, load_stats(shards))
    opt = torch.optim.AdamW(planner.parameters(), lr=1e-4)
    planner.train()
    it = iter(loader)
    seen, t0 = 0, 0.0
    for i in range(steps + 2):
        if i == 2:  # the first steps warm up allocators and caches
            t0, seen = time.perf_counter(), 0
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        loss = planner.loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        seen += int(batch["traj"].shape[0])
    dt = time.perf_counter() - t0
    return {
        "samples_per_s": round(seen / dt, 1),
        "batch_size": cfg.batch_size,
        "threads": threads,
        "steps": steps,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("shards", type=Path)
    ap.add_argument("--split", default="test")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--runs", type=int, default=30, help="timed plans per setting")
    ap.add_argument("--limit", type=int, default=None, help="score only the first N rows")
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--train-threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--out", type=Path, default=Path("bench/out/latency.json"))
    args = ap.parse_args()

    mcfg = M.MetricsConfig()
    torch.set_num_threads(args.threads)
    planner, meta = planner_from_checkpoint(args.ckpt)
    full = ShardDataset(args.shards, args.split, data_config_for(meta, mcfg))
    n_rows = len(full) if args.limit is None else min(args.limit, len(full))
    ds = torch.utils.data.Subset(full, range(n_rows))
    first, _ = collate_with_ids([full[0]])
    first = batch_to(first, "cpu")
    rows = []
    for sampler, steps in SETTINGS:
        cfg = EvalConfig(sampler=sampler, steps=steps, device="cpu")
        lat = measure_latency(planner, first, sampler, steps, args.runs)
        res = predict(planner, ds, cfg, torch.device("cpu"))
        score = M.evaluate(res["pred"], res["gt"], res["goal"], res["obst"], mcfg)
        n_steps = len(planner.diffusion.timesteps(sampler, steps))  # type: ignore[attr-defined]
        rows.append(
            {
                "sampler": sampler,
                "steps": n_steps,
                "latency_s": lat,
                **{k: score[k] for k in ("FDE", "ISR", "PCR", "Jerk", "n")},
            }
        )
        print(
            f"{sampler:5s} {n_steps:4d} steps: {lat * 1e3:7.1f} ms/plan  FDE {score['FDE']:.3f} m  "
            f"ISR {score['ISR']:5.1f} %  PCR {score['PCR']:5.1f} %",
            flush=True,
        )
    ref = rows[0]["FDE"]
    for r in rows:
        r["fde_loss_vs_ddpm"] = (r["FDE"] - ref) / ref if ref > 0 else 0.0
        r["meets_goal"] = bool(r["latency_s"] <= GOAL_S and r["fde_loss_vs_ddpm"] <= GOAL_FDE_LOSS)
    thr = throughput(args.ckpt, args.shards, args.train_steps, args.train_threads)
    print(
        f"training: {thr['samples_per_s']} samples/s "
        f"(batch {thr['batch_size']}, {thr['threads']} threads)"
    )
    out = {
        "checkpoint": str(args.ckpt),
        "model": meta.get("model"),
        "ablate": meta.get("ablate"),
        "split": args.split,
        "device": "cpu",
        "cpu": platform.processor() or platform.machine(),
        "threads": args.threads,
        "batch": 1,
        "goal": {"latency_s": GOAL_S, "fde_loss": GOAL_FDE_LOSS},
        "settings": rows,
        "training": thr,
        "metrics_config": dataclasses.asdict(mcfg),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
