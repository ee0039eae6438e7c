"""The planners-that-see targets (issue 14), measured from a results table and its runs.

    python bench/targets.py --profile bench --results reports/bench/results.json --runs runs
    python bench/targets.py --profile quick                      # reports/results.json

For each target it prints and writes (``--out``, default ``bench/out/targets_<profile>.json``)
the measured figure, the target and whether it is met. With ``--runs`` (the run folders
whose ``eval_test/per_sample.parquet`` the table was made from) each figure also gets a
95 % bootstrap interval over the test samples, and the comparisons (the shuffled scenes
against DRIFT, DRIFT's jerk against DTG's) a paired one: the same resampled samples for
both rows, since they are scored on the same samples.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
RESAMPLES = 2000

#: (name, row, metric, op, target) on the test split, issue 14's bench table
BENCH = [
    ("DRIFT PCR_line_hits (%)", "drift", "PCR_line_hits", "<=", 35.0),
    ("DRIFT PCR (%)", "drift", "PCR", "<=", 10.0),
    ("DRIFT ISR (%)", "drift", "ISR", ">=", 85.0),
    ("DRIFT FDE (m)", "drift", "FDE", "<=", 0.15),
    ("scenes shuffled PCR_line_hits (%)", "drift_scene_shuffled", "PCR_line_hits", ">=", 75.0),
]
#: run folder of each row (as ``drift report`` names them)
RUN_OF = {"drift": "drift", "dtg": "dtg", "drift_scene_shuffled": "drift_scene_shuffled"}


def _per_sample(runs: Path | None, row: str) -> dict[str, np.ndarray] | None:
    if runs is None:
        return None
    path = runs / RUN_OF[row] / "eval_test" / "per_sample.parquet"
    if not path.is_file():
        return None
    t = pq.read_table(path).to_pydict()
    order = np.argsort(np.asarray(t["sample_id"]))
    return {k: np.asarray(v)[order] for k, v in t.items() if k != "sample_id"} | {
        "sample_id": np.asarray(t["sample_id"])[order]
    }


def _figure(d: dict[str, np.ndarray], metric: str, idx: np.ndarray) -> float:
    col, fde = d["collided"][idx].astype(bool), d["fde"][idx]
    if metric == "PCR":
        return float(100 * col.mean())
    if metric == "ISR":
        return float(100 * d["success"][idx].astype(bool).mean())
    if metric == "FDE":
        return float(fde.mean())
    if metric == "Jerk":
        return float(d["jerk"][idx].mean())
    if metric == "PCR_line_hits":
        hit = d["line_hits"][idx].astype(bool)
        return float(100 * col[hit].mean()) if hit.any() else float("nan")
    raise ValueError(metric)


def _interval(values: list[float]) -> list[float]:
    lo, hi = np.nanpercentile(values, [2.5, 97.5])
    return [round(float(lo), 4), round(float(hi), 4)]


def _boot(
    a: dict[str, np.ndarray],
    metric: str,
    b: dict[str, np.ndarray] | None = None,
    ratio: bool = False,
) -> list[float]:
    """95 % interval of ``metric`` of ``a`` (or of a − b, a / b with ``ratio``), resampling
    the test samples with replacement (paired where ``b`` is given)."""
    rng = np.random.default_rng(0)
    n = len(a["fde"])
    out = []
    for _ in range(RESAMPLES):
        idx = rng.integers(0, n, n)
        x = _figure(a, metric, idx)
        if b is not None:
            y = _figure(b, metric, idx)
            x = x / y if ratio else x - y
        out.append(x)
    return _interval(out)


def _met(value: float, op: str, target: float) -> bool:
    return bool(value <= target) if op == "<=" else bool(value >= target)


def targets(results: dict[str, Any], profile: str, runs: Path | None) -> list[dict[str, Any]]:
    test = results["test"]
    rows: list[dict[str, Any]] = []
    per = {r: _per_sample(runs, r) for r in RUN_OF} if runs is not None else {}
    if runs is not None:
        ids = [p["sample_id"] for p in per.values() if p is not None]
        if any(not np.array_equal(ids[0], i) for i in ids[1:]):
            raise SystemExit("the runs' per_sample files do not hold the same test samples")
    if profile == "bench":
        for name, row, metric, op, target in BENCH:
            value = float(test[row][metric])
            entry = {"target": name, "measured": round(value, 4), "op": op, "goal": target}
            entry["met"] = _met(value, op, target)
            if per.get(row) is not None:
                entry["interval_95"] = _boot(per[row], metric)  # type: ignore[arg-type]
            rows.append(entry)
        ratio = float(test["drift"]["Jerk"]) / float(test["dtg"]["Jerk"])
        entry = {"target": "DRIFT jerk / DTG jerk", "measured": round(ratio, 4), "op": "<="}
        entry |= {"goal": 1.3, "met": _met(ratio, "<=", 1.3)}
        if per.get("drift") is not None and per.get("dtg") is not None:
            entry["interval_95"] = _boot(per["drift"], "Jerk", per["dtg"], ratio=True)  # type: ignore[arg-type]
        rows.append(entry)
    gap = float(test["drift_scene_shuffled"]["PCR_line_hits"]) - float(
        test["drift"]["PCR_line_hits"]
    )
    entry = {
        "target": "scenes shuffled PCR_line_hits − DRIFT's (points)",
        "measured": round(gap, 4),
        "op": ">=",
        "goal": 15.0,
        "met": _met(gap, ">=", 15.0),
    }
    a, b = per.get("drift_scene_shuffled"), per.get("drift")
    if a is not None and b is not None:
        entry["interval_95"] = _boot(a, "PCR_line_hits", b)
    rows.append(entry)
    return rows


def orderings(results: dict[str, Any], runs: Path) -> list[dict[str, Any]]:
    """Every row's test ISR, PCR_line_hits, FDE and Jerk minus DRIFT's, with paired 95 %
    intervals: which of the paper's orderings hold beyond resampling noise."""
    test = results["test"]
    base = _per_sample(runs, "drift") if "drift" in test else None
    out: list[dict[str, Any]] = []
    if base is None:
        return out
    for slug, row in test.items():
        if slug == "drift":
            continue
        path = runs / str(row.get("run", slug)) / "eval_test" / "per_sample.parquet"
        if not path.is_file():
            continue
        RUN_OF.setdefault(slug, str(row.get("run", slug)))
        other = _per_sample(runs, slug)
        if other is None or not np.array_equal(other["sample_id"], base["sample_id"]):
            continue
        entry: dict[str, Any] = {"row": slug}
        for metric in ("ISR", "PCR_line_hits", "FDE", "Jerk"):
            diff = _figure(other, metric, np.arange(len(other["fde"]))) - _figure(
                base, metric, np.arange(len(base["fde"]))
            )
            entry[metric] = {
                "minus_drift": round(diff, 4),
                "interval_95": _boot(other, metric, base),
            }
        out.append(entry)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", choices=("quick", "bench"), default="quick")
    ap.add_argument("--results", type=Path, default=None)
    ap.add_argument("--runs", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    default = "reports/results.json" if args.profile == "quick" else "reports/bench/results.json"
    results = json.loads((args.results or ROOT / default).read_text())
    rows = targets(results, args.profile, args.runs)
    for r in rows:
        ci = f" [{r['interval_95'][0]:g}, {r['interval_95'][1]:g}]" if "interval_95" in r else ""
        print(
            f"{r['target']}: {r['measured']:g}{ci} (target {r['op']} {r['goal']:g}): "
            f"{'met' if r['met'] else 'not met'}"
        )
    order = orderings(results, args.runs) if args.runs is not None else []
    for o in order:
        parts = [
            f"{m} {o[m]['minus_drift']:+.3g} [{o[m]['interval_95'][0]:+.3g}, "
            f"{o[m]['interval_95'][1]:+.3g}]"
            for m in ("ISR", "PCR_line_hits", "FDE", "Jerk")
        ]
        print(f"{o['row']} minus DRIFT: " + "; ".join(parts))
    out = args.out or ROOT / "bench" / "out" / f"targets_{args.profile}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    body = {"profile": args.profile, "targets": rows, "minus_drift": order}
    out.write_text(json.dumps(body, indent=2) + "\n")


if __name__ == "__main__":
    main()
