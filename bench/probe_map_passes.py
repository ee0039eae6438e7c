"""Probe: which beams may clear a map cell (issue 13, maps that match the world).

Builds each bag's occupancy map again from its extract folder and registered poses,
once per variant of the ``map`` section (``--variant key=value,key=value``; the empty
variant is params.yaml as it is), and scores each against the simulator's true layout.
``beam_pass_height_m=none`` is the 2-D traversal, where a beam clears every cell under
it at any height. Scores:

- precision and recall of occupied cells (on known cells, one cell of tolerance);
- ``true_occupied_mapped_free``: the share of all true obstacle cells that the map
  calls free (unknown is lethal for planning, free is not);
- the free / occupied / unknown cell counts, and the share of poses with free space.

Prints one JSON line per bag and setting, then a table, and writes them (``--out``).

    python bench/probe_map_passes.py --extract extract --register register \\
        --truth data/sim/truth --variant beam_pass_height_m=none \\
        --variant beam_pass_height_m=0.3 --variant beam_pass_height_m=0.3,occupied_ratio=0.1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from pipeline.config import from_section, section
    from pipeline.grids.mapping import MapConfig, build_map
    from pipeline.io.extracted import extract_folders

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--extract", type=Path, required=True)
    ap.add_argument("--register", type=Path, required=True)
    ap.add_argument("--truth", type=Path, required=True, help="folder of *.occupancy.npz")
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--variant", action="append", default=[], help="key=value,key=value")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "probe_map_passes.json")
    args = ap.parse_args()

    base = from_section(MapConfig, section("map", args.params))
    variants: list[dict[str, Any]] = []
    for text in args.variant or [""]:
        over: dict[str, Any] = {}
        for item in filter(None, text.split(",")):
            key, value = item.split("=", 1)
            over[key.strip()] = None if value.strip() == "none" else yaml.safe_load(value)
        variants.append(over)
    rows: list[dict[str, Any]] = []
    for folder in extract_folders(args.extract):
        for over in variants:
            cfg = dataclasses.replace(base, **over)
            with tempfile.TemporaryDirectory() as tmp:
                report, _ = build_map(folder, args.register, Path(tmp), cfg, args.truth, force=True)
            vt = report.get("vs_truth", {})
            row = {
                "bag": folder.bag_id,
                "variant": over,
                "precision": vt.get("precision"),
                "recall": vt.get("recall"),
                "true_occupied_mapped_free": vt.get("true_occupied_mapped_free"),
                "cells": report["cells"],
                "poses_with_free_space": report["poses_with_free_space"],
                "seconds": report["seconds"],
            }
            print(json.dumps(row), flush=True)
            rows.append(row)
    print(f"{'bag':<28} {'variant':<44} {'prec':>6} {'recall':>6} {'occ->free':>9} "
          f"{'free':>8} {'unknown':>8} {'poses ok':>8} {'s':>6}")  # fmt: skip
    for r in rows:
        c = r["cells"]
        v = ",".join(f"{k}={x}" for k, x in r["variant"].items()) or "params.yaml"
        print(
            f"{r['bag']:<28} {v:<44} {r['precision']:>6.3f} {r['recall']:>6.3f} "
            f"{r['true_occupied_mapped_free']:>9.3f} {c['free']:>8} {c['unknown']:>8} "
            f"{r['poses_with_free_space']:>8.3f} {r['seconds']:>6.1f}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
