"""How far one row's test figures move with the training seed.

For every seed it writes a copy of params.yaml with ``train.seed`` set, trains the row
with ``drift train`` into ``OUT/<model>_s<seed>``, and scores it with ``drift eval`` on
the split, plain and with ``--shuffle-scenes``. It prints one line per seed and the
range and mean of each figure, and writes them as JSON (``--json``).

    python bench/seeds.py dataset --seeds 0 1 2 --out runs_seeds

``--eval-shards`` scores the runs on another dataset instead (a validation set from
held-out drives, ``bench/val_dataset.sh``), so that settings are compared away from the
test split; its figures go into ``eval_<split>_<--eval-name>/``.

The DAG's own row is seed ``train.seed`` (0); the others are outside ``dvc repro``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("ISR", "PCR", "FDE", "Jerk", "PCR_line_hits", "PCR_line_clear", "plan_spread_m")


def _run(args: list[str]) -> None:
    bindir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    subprocess.run(args, check=True, cwd=ROOT, env=env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("shards", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--model", default="drift")
    ap.add_argument("--split", default="test")
    ap.add_argument("--eval-shards", type=Path, default=None, help="score on this dataset")
    ap.add_argument("--eval-name", default="val", help="suffix of its eval folders")
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--out", type=Path, default=ROOT / "runs_seeds")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "seeds.json")
    args = ap.parse_args()
    base = yaml.safe_load(args.params.read_text())
    rows: list[dict[str, Any]] = []
    for seed in args.seeds:
        run = args.out / f"{args.model}_s{seed}"
        run.mkdir(parents=True, exist_ok=True)
        params = dict(base)
        params["train"] = {**base["train"], "seed": seed}
        ppath = run / "params.yaml"
        ppath.write_text(yaml.safe_dump(params, sort_keys=False))
        if not (run / "model.pt").is_file():
            _run(["drift", "train", str(args.shards), "--out", str(run), "--model", args.model,
                  "--params", str(ppath)])  # fmt: skip
        row: dict[str, Any] = {"seed": seed}
        for shuffled in (False, True):
            flag = ["--shuffle-scenes"] if shuffled else []
            tag = f"_{args.eval_name}" if args.eval_shards else ""
            sub = f"eval_{args.split}{tag}{'_shuffled' if shuffled else ''}"
            metrics = run / sub / "metrics.json"
            if not metrics.is_file():
                _run(["drift", "eval", str(run), str(args.eval_shards or args.shards),
                      "--split", args.split, "--out", str(metrics), "--params", str(ppath),
                      *flag])  # fmt: skip
            got = json.loads(metrics.read_text())
            key = "shuffled" if shuffled else "plain"
            row[key] = {k: got.get(k) for k in FIGURES}
        row["shuffle_gap_line_hits"] = (
            row["shuffled"]["PCR_line_hits"] - row["plain"]["PCR_line_hits"]
        )
        rows.append(row)
        print(json.dumps(row))
    summary: dict[str, Any] = {
        "model": args.model,
        "split": args.split,
        "scored_on": str(args.eval_shards or args.shards),
        "seeds": rows,
    }
    for key in FIGURES:
        vals = [r["plain"][key] for r in rows if r["plain"][key] is not None]
        if vals:
            summary[key] = {"min": min(vals), "max": max(vals), "mean": sum(vals) / len(vals)}
    gaps = [r["shuffle_gap_line_hits"] for r in rows]
    summary["shuffle_gap_line_hits"] = {
        "min": min(gaps),
        "max": max(gaps),
        "mean": sum(gaps) / len(gaps),
    }
    print(json.dumps({k: v for k, v in summary.items() if k != "seeds"}))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
