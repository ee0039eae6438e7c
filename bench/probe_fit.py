"""Probe: does a planner built from params.yaml fit, and carry over, detours on real shards?

`bench/probe_overfit.py` asks it of fabricated posts; this asks it of a dataset that the
pipeline wrote (`dvc repro` leaves one in `dataset/`). It trains one planner for
``--steps`` steps with the preset's model, loss and data settings, on either

- ``--fit hits``: a fixed set of ``--rows`` train-part rows whose straight line to the
  goal collides (can the model memorise the detours it is shown?), or
- ``--fit all``: every train-part row, drawn at random each step with the preset's
  augmentation (does what it learns carry over?),

and scores, with the project's metrics against each row's full obstacle band:

- ``fit``: the first ``--rows`` train-part line-hit rows (the training rows for ``hits``);
- ``val``: up to ``--val-rows`` rows of the train split's validation part (never test).

Prints one JSON line and writes it (``--out``).

    python bench/probe_fit.py --dataset dataset --fit hits --rows 256 --steps 400
    python bench/probe_fit.py --dataset dataset --fit all --steps 1500 --set loss.coll=10
    python bench/probe_fit.py --fit all --set model.goal_frame=false --set data.line_hit_share=null

The defaults are the shipped settings (goal frame, line-hit share); the second line is
the local-frame row of docs/DECISIONS.md's table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def override(params: dict[str, Any], preset: str, item: str) -> None:
    """``loss.coll=10`` (train.loss), ``data.line_hit_share=null`` (train.data),
    ``model.goal_frame=false`` (train.model), ``lr=0.005`` (the preset itself), else the
    preset's model: ``gtgru.hidden=128``. The value is YAML."""
    key, value = item.split("=", 1)
    *path, leaf = key.split(".")
    train = params["train"]
    if path[:1] in (["loss"], ["data"], ["model"]):
        node = train.setdefault(path[0], {})
        path = path[1:]
    elif not path:
        node = train["presets"][preset]
    else:
        node = train["presets"][preset].setdefault("model", {})
    for part in path:
        node = node.setdefault(part, {})
    node[leaf] = yaml.safe_load(value)


_SPLIT_KEYS = ("PCR_line_hits", "PCR_line_clear")


def _line_hits(rows: list[dict[str, Any]], mcfg: Any) -> np.ndarray:
    """Per row: the straight line to its goal collides with its obstacle points (PCR's test)."""
    from drift import metrics as M

    goal = np.stack([r["goal"] for r in rows])
    obst = [np.asarray(r["obstacles"]) for r in rows]
    return M.line_collides(goal, obst, mcfg)


def _score(planner: Any, rows: list[dict[str, Any]], mcfg: Any, seed: int) -> dict[str, float]:
    from drift import metrics as M
    from drift.data import collate

    preds = []
    with torch.no_grad():
        for i in range(0, len(rows), 64):
            batch = collate(rows[i : i + 64])
            g = torch.Generator().manual_seed(seed)
            preds.append(planner.sample(batch, sampler="ddim", steps=10, generator=g).numpy())
    pred = np.concatenate(preds)
    gt = np.stack([r["traj"] for r in rows])
    goal = np.stack([r["goal"] for r in rows])
    obst = [np.asarray(r["obstacles"]) for r in rows]
    res = M.evaluate(pred, gt, goal, obst, mcfg)
    hit = M.collisions(pred, obst, mcfg.collision_radius, mcfg.densify_m)
    split = M.against_straight_line(hit, goal, obst, mcfg)
    return {
        "n": len(rows),
        "ISR": round(float(res["ISR"]), 2),
        "PCR": round(float(res["PCR"]), 2),
        "FDE": round(float(res["FDE"]), 3),
        "Jerk": round(float(res["Jerk"]), 2),
        "line_hits": int(_line_hits(rows, mcfg).sum()),
        **{k: None if split[k] is None else round(float(split[k]), 2) for k in _SPLIT_KEYS},
    }


def main() -> None:
    from drift import metrics as M
    from drift.data import ShardDataset, collate, load_stats
    from drift.models.registry import build_planner
    from drift.train import line_hit_weights, train_config

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--dataset", type=Path, default=ROOT / "dataset")
    ap.add_argument("--model", default="drift")
    ap.add_argument("--ablate", default=None)
    ap.add_argument("--fit", choices=("hits", "all"), default="hits")
    ap.add_argument("--rows", type=int, default=256)
    ap.add_argument("--val-rows", type=int, default=400)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--score-every", type=int, default=0, help="also score every N steps")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="override (see override())")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_fit.json")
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
    score_cfg = dataclasses.replace(cfg.data, augment=False, max_obstacles=None, cache=False)
    plain = ShardDataset(args.dataset, "train", score_cfg, part="train")
    val = ShardDataset(args.dataset, "train", score_cfg, part="val", share=plain)

    # the first --rows line-hit rows of the train part, in a seeded order
    order = np.random.default_rng(args.seed).permutation(len(plain))
    fit_rows: list[dict[str, Any]] = []
    for i in order:
        r = plain[int(i)]
        if _line_hits([r], mcfg)[0]:
            fit_rows.append(r)
            if len(fit_rows) == args.rows:
                break
    vorder = np.random.default_rng(args.seed + 1).permutation(len(val))[: args.val_rows]
    val_rows = [val[int(i)] for i in vorder]

    if args.fit == "hits":
        # training rows: the same rows with L_coll's capped obstacle set
        train_ds = ShardDataset(
            args.dataset, "train", dataclasses.replace(cfg.data, augment=False), share=plain
        )
        ids = {r["sample_id"] for r in fit_rows}
        pos = {sid: k for k, sid in enumerate(train_ds.sample_ids())}
        pool = [train_ds[pos[s]] for s in ids]
        draw = lambda g: [pool[j] for j in g.choice(len(pool), cfg.batch_size, replace=False)]  # noqa: E731
    else:
        # the training sampler's own weights (train.data.line_hit_share)
        train_ds = ShardDataset(args.dataset, "train", cfg.data, part="train", share=plain)
        weights = line_hit_weights(train_ds, cfg.data.line_hit_share, mcfg)
        prob = None if weights is None else weights / weights.sum()
        n_train = len(train_ds)
        draw = lambda g: [  # noqa: E731
            train_ds[int(j)] for j in g.choice(n_train, cfg.batch_size, replace=True, p=prob)
        ]

    model_cfg = dict(cfg.model)
    if args.model == "drift":
        model_cfg["loss"] = dataclasses.asdict(cfg.loss)
    planner = build_planner(args.model, args.ablate, model_cfg, load_stats(args.dataset))
    opt = torch.optim.AdamW(planner.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    stage1 = round(args.steps * cfg.stage1_epochs / max(1, cfg.epochs))
    warm = min(cfg.warmup_steps, args.steps // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda s: (
            min(1.0, (s + 1) / max(1, warm))
            * 0.5
            * (1 + np.cos(np.pi * min(s, args.steps) / args.steps))
        ),
    )
    gen = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    losses: list[float] = []
    curve: list[dict[str, Any]] = []
    for step in range(args.steps):
        planner.train()
        batch = collate(draw(gen))
        out = planner.loss(batch, cfg.loss.stage(1 if step < stage1 else 2))
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(planner.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        losses.append(float(out["loss"].detach()))
        if args.score_every and (step + 1) % args.score_every == 0 and step + 1 < args.steps:
            planner.eval()
            point = {"step": step + 1, "fit_rows": _score(planner, fit_rows, mcfg, 0)}
            point["val"] = _score(planner, val_rows, mcfg, 0)
            curve.append(point)
            print(json.dumps(point), file=sys.stderr, flush=True)
        if (step + 1) % max(1, args.steps // 5) == 0:
            parts = {k: round(float(v), 4) for k, v in out.items()}
            print(f"step {step + 1}: {parts}", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    planner.eval()
    result = {
        "model": args.model,
        "ablate": args.ablate,
        "fit": args.fit,
        "set": args.set,
        "goal_frame": bool(cfg.model.get("goal_frame", False)),
        "line_hit_share": cfg.data.line_hit_share,
        "preset": args.preset,
        "steps": args.steps,
        "batch_size": cfg.batch_size,
        "seed": args.seed,
        "seconds": round(seconds, 1),
        "samples_per_s": round(args.steps * cfg.batch_size / seconds, 1),
        "final_loss": round(float(np.mean(losses[-20:])), 4),
        "fit_rows": _score(planner, fit_rows, mcfg, 0),
        "val": _score(planner, val_rows, mcfg, 0),
        "curve": curve,
    }
    print(json.dumps(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
