"""Cost of the DAG, stage by stage, in seconds and seconds per simulated second (issue 12).

Usage: ``python bench/dag_cost.py LOG [--params params.yaml] [--profile quick] [--out FILE]``

``LOG`` is the output of ``dvc repro`` with each line prefixed by its Unix time:
``dvc repro 2>&1 | while IFS= read -r l; do echo "$(date +%s) $l"; done > LOG``.
A stage runs from its ``Running stage 'NAME'`` line to the next stage's (the last one
to the log's last line). Skipped stages ("didn't change") cost nothing and are
listed as such. The simulated seconds come from ``simulate.worlds x
simulate.duration_s`` of ``--params``.

Prints and writes ``bench/out/dag_cost_<profile>.json``: per stage the wall seconds and
seconds per simulated second, the data chain's total (simulate .. filter-challenge), the
training rows', the evaluations', and the whole DAG's, with the machine's CPU count.

A data stage the log skipped counts with the seconds its own run report gives
(``--reports``: ``<stage>.json``'s ``seconds_total``, or its bags' ``seconds`` summed),
listed under ``from_run_reports``; without a report it counts nothing. ``--runs`` adds
``training_loop_s``: the optimizer loops alone (``train_summary.json`` ``seconds``) of
the rows the log trained. ``--note`` and ``--caveat`` are copied into the record.
"""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
DATA = ("simulate", "extract", "register", "map", "label", "shard", "filter-challenge")
LINE = re.compile(r"^(\d+(?:\.\d+)?) (.*)$")
RUNNING = re.compile(r"Running stage '([^']+)'")


def stage_seconds(log: Path) -> tuple[dict[str, float], list[str]]:
    """(stage -> wall seconds, stages skipped as unchanged) from a timestamped log."""
    starts: list[tuple[str, float]] = []
    skipped: list[str] = []
    last = 0.0
    for raw in log.read_text(errors="replace").splitlines():
        m = LINE.match(raw)
        if not m:
            continue
        t, text = float(m.group(1)), m.group(2)
        last = max(last, t)
        if r := RUNNING.search(text):
            starts.append((r.group(1), t))
        elif (s := re.search(r"Stage '([^']+)' didn't change", text)) is not None:
            skipped.append(s.group(1))
    seconds: dict[str, float] = {}
    for i, (name, t) in enumerate(starts):
        end = starts[i + 1][1] if i + 1 < len(starts) else last
        seconds[name] = seconds.get(name, 0.0) + max(end - t, 0.0)
    return seconds, skipped


def report_seconds(path: Path) -> float | None:
    """A stage's seconds from its run report (``drift-data STAGE --report``), if any."""
    if not path.is_file():
        return None
    rep = json.loads(path.read_text())
    if "seconds_total" in rep:
        return float(rep["seconds_total"])
    bags = rep.get("bags") or {}
    secs = [b.get("seconds") for b in bags.values() if isinstance(b.get("seconds"), (int, float))]
    return float(sum(secs)) if secs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--reports", type=Path, default=ROOT / "reports" / "pipeline")
    ap.add_argument("--runs", type=Path, default=None)
    ap.add_argument("--note", default=None)
    ap.add_argument("--caveat", action="append", default=[])
    args = ap.parse_args()
    seconds, skipped = stage_seconds(args.log)
    reported = {
        name: got
        for name in DATA
        if name in skipped
        and name not in seconds
        and (got := report_seconds(args.reports / f"{name}.json")) is not None
    }
    seconds = {**reported, **seconds}
    from_reports = list(reported)
    skipped = [n for n in skipped if n not in reported]
    sim = yaml.safe_load(args.params.read_text())["simulate"]
    sim_s = float(sim["worlds"]) * float(sim["duration_s"])
    data = {k: v for k, v in seconds.items() if k in DATA}
    train = {k: v for k, v in seconds.items() if k.startswith("train@")}
    evals = {k: v for k, v in seconds.items() if k.startswith("eval")}
    result = {
        "profile": args.profile,
        "log": str(args.log),
        "simulated_s": sim_s,
        "cpus": os.cpu_count(),
        "stages_s": {k: round(v, 1) for k, v in seconds.items()},
        "data_s_per_simulated_s": {k: round(v / sim_s, 4) for k, v in data.items()},
        "skipped_unchanged": skipped,
        "data_chain_s": round(sum(data.values()), 1),
        "training_s": round(sum(train.values()), 1),
        "evaluation_s": round(sum(evals.values()), 1),
        "total_s": round(sum(seconds.values()), 1),
        "from_run_reports": from_reports,
    }
    if args.runs is not None:
        loops = [
            json.loads(f.read_text())["seconds"]
            for k in train
            if (f := args.runs / k.split("@", 1)[1] / "train_summary.json").is_file()
        ]
        result["training_loop_s"] = round(sum(loops), 1)
    if args.note:
        result["note"] = args.note
    if args.caveat:
        result["caveats"] = args.caveat
    out = args.out or OUT / f"dag_cost_{args.profile}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
