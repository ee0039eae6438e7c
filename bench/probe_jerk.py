"""Probe: where does a checkpoint's jerk come from, and what lowers it at what cost?

Plans up to ``--rows`` rows of the train split's validation part (never test) with the
checkpoint under each sampler of ``--samplers`` and reports, with the project's metrics
(ISR, PCR, FDE, Jerk, ``PCR_line_hits``):

- the jerk per third difference along the plan (origin prepended), for the plans and for
  the ground truth, to tell a wiggle at the start (the first waypoint against the
  origin) from one spread along the plan;
- the same scores for the ground truth itself, and after each ``--smooth`` filter (a
  fixed linear map of the 16 waypoints with the origin held): ``none``, ``ma3`` (3-tap
  moving average), ``sg5`` (a cubic Savitzky–Golay fit over 5 waypoints), ``polyD`` (a
  least-squares polynomial of degree D in time through the origin: ``poly5`` is a
  quintic), ``mjL`` (least squares with λ = L times the summed squared third
  differences, the origin held).

Prints one JSON line and writes it (``--out``).

    python bench/probe_jerk.py --ckpt runs/drift --dataset dataset --rows 1000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def smoother(name: str, n: int) -> np.ndarray:
    """(n, n+1) matrix: smoothed waypoints from [origin, w_1..w_n] (origin stays 0)."""
    m = n + 1
    if name == "none":
        a = np.eye(m)
    elif name == "ma3":
        a = np.zeros((m, m))
        for i in range(m):
            lo, hi = max(0, i - 1), min(m, i + 2)
            a[i, lo:hi] = 1.0 / (hi - lo)
    elif name == "sg5":
        a = np.zeros((m, m))
        for i in range(m):
            lo, hi = max(0, min(i - 2, m - 5)), min(m, max(i + 3, 5))
            t = np.arange(lo, hi) - i
            v = np.vander(t, 4, increasing=True)
            a[i, lo:hi] = np.linalg.pinv(v)[0]
    elif name.startswith("poly") and name[4:].isdigit():
        t = np.arange(m) / n
        deg = int(name[4:])
        v = np.vander(t, deg + 1, increasing=True)[:, 1:]  # no constant: through the origin
        a = v @ np.linalg.pinv(v)
    elif name.startswith("mj"):
        # jerk-regularised least squares: min Σ‖w − p‖² + λ Σ‖Δ³w‖², origin held at 0
        lam = float(name[2:])
        d3 = np.diff(np.eye(m), n=3, axis=0)[:, 1:]
        free = np.linalg.solve(np.eye(n) + lam * d3.T @ d3, np.eye(n))
        a = np.zeros((m, m))
        a[1:, 1:] = free
    else:
        raise SystemExit(f"unknown smoother {name}")
    return a[1:]


def main() -> None:
    from drift import metrics as M
    from drift.data import ShardDataset, collate
    from drift.evaluate import data_config_for
    from drift.models.registry import planner_from_checkpoint
    from pipeline.config import load_params

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ckpt", type=Path, default=ROOT / "runs" / "drift")
    ap.add_argument("--dataset", type=Path, default=ROOT / "dataset")
    ap.add_argument("--rows", type=int, default=1000)
    ap.add_argument("--samplers", default="ddim:10,ddim:20,ddpm:100")
    ap.add_argument("--smooth", default="none,ma3,sg5,poly5")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_jerk.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    params = load_params(ROOT / "params.yaml")
    mcfg = M.MetricsConfig(**params.get("metrics", {}))
    planner, meta = planner_from_checkpoint(args.ckpt, torch.device("cpu"))
    planner.eval()
    cfg = data_config_for(meta, mcfg)
    val = ShardDataset(args.dataset, "train", cfg, part="val")
    order = np.random.default_rng(args.seed).permutation(len(val))[: args.rows]
    rows = [val[int(i)] for i in order]
    gt = np.stack([r["traj"] for r in rows])
    goal = np.stack([r["goal"] for r in rows])
    obst = [np.asarray(r["obstacles"]) for r in rows]
    line_hit = M.line_collides(goal, obst, mcfg)

    def d3(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.diff(M.with_origin(p), n=3, axis=1), axis=-1) / mcfg.dt**3

    def score(pred: np.ndarray) -> dict[str, Any]:
        res = M.evaluate(pred, gt, goal, obst, mcfg)
        hit = M.collisions(pred, obst, mcfg.collision_radius, mcfg.densify_m)
        split = M.against_straight_line(hit, goal, obst, mcfg)
        return {
            "ISR": round(float(res["ISR"]), 2),
            "PCR": round(float(res["PCR"]), 2),
            "FDE": round(float(res["FDE"]), 3),
            "Jerk": round(float(res["Jerk"]), 1),
            "PCR_line_hits": round(float(split["PCR_line_hits"]), 2),
        }

    out: dict[str, Any] = {
        "ckpt": str(args.ckpt),
        "step": meta.get("step"),
        "rows": len(rows),
        "line_hit_rows": int(line_hit.sum()),
        "gt": {
            "Jerk": round(float(d3(gt).mean()), 1),
            "jerk_by_index": [round(float(v), 1) for v in d3(gt).mean(0)],
        },
        "samplers": {},
    }
    gfull = M.with_origin(gt.astype(np.float64))
    for name in args.smooth.split(","):
        fit = np.einsum("ij,bjk->bik", smoother(name, gt.shape[1]), gfull)
        out["gt"][name] = score(fit)
        out["gt"][name]["max_dev_m_p95"] = round(
            float(np.quantile(np.linalg.norm(fit - gt, axis=-1).max(1), 0.95)), 3
        )
    for spec in args.samplers.split(","):
        sampler, steps = spec.split(":")
        t0 = time.perf_counter()
        preds = []
        with torch.no_grad():
            for i in range(0, len(rows), 128):
                g = torch.Generator().manual_seed(args.seed)
                b = collate(rows[i : i + 128])
                preds.append(planner.sample(b, sampler=sampler, steps=int(steps), generator=g))
        pred = torch.cat(preds).numpy().astype(np.float64)
        entry: dict[str, Any] = {
            "plan_s": round(time.perf_counter() - t0, 1),
            "jerk_by_index": [round(float(v), 1) for v in d3(pred).mean(0)],
        }
        full = M.with_origin(pred)
        for name in args.smooth.split(","):
            a = smoother(name, pred.shape[1])
            entry[name] = score(np.einsum("ij,bjk->bik", a, full))
        out["samplers"][spec] = entry
        print(spec, json.dumps(entry), file=sys.stderr, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
