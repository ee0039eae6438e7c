"""The README's "measured figures" block, generated from the JSON the pipeline writes.

Sources, all under ``reports/`` (committed with each DAG run):

- ``pipeline/register.json``: registration error per bag (planar ATE, odometry vs registered)
  and scans/s;
- ``pipeline/map.json``: occupancy precision/recall against the simulator's truth;
- ``pipeline/label.json``: labels per split, labels/s, the own-cloud check;
- ``challenge/challenge.json``: the challenge subset and its criteria;
- ``dataset.json``: the dataset's adequacy record (``meta/stats.json`` ``_adequacy``) and
  counts, copied there by ``drift report`` so that it is committed with the tables.

``drift report --readme`` pastes the block between ``<!-- figures:start -->`` and
``<!-- figures:end -->``; ``tests/test_readme_generated.py`` fails when the README's block
differs from what these files give. A figure that no file holds is not printed.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pathlib import Path

FIGURES_START = "<!-- figures:start -->"
FIGURES_END = "<!-- figures:end -->"
DATASET_SUMMARY = "dataset.json"


def load_json_or_empty(path: Path) -> dict[str, Any]:
    """A JSON object file, or {} when it is absent, unreadable or not an object."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def write_dataset_summary(dataset: Path, out: Path) -> Path | None:
    """Copy the dataset's counts and adequacy record to ``out/dataset.json`` (None if the
    dataset has no meta/ files; an existing summary is then kept)."""
    from pipeline.atomic import write_json

    info = load_json_or_empty(dataset / "meta" / "info.json")
    stats = load_json_or_empty(dataset / "meta" / "stats.json")
    if not info and not stats:
        return None
    summary = {
        "counts": info.get("counts"),
        "labels_dropped": info.get("labels_dropped"),
        "bag_ids": info.get("bag_ids"),
        "adequacy": stats.get("_adequacy"),
    }
    path = out / DATASET_SUMMARY
    write_json(path, summary)
    return path


def _num(value: Any, digits: int, unit: str = "") -> str:
    if value is None:
        return "—"
    if isinstance(value, int) and not isinstance(value, bool):
        return f"{value:,}{unit}"
    return f"{float(value):,.{digits}f}{unit}"


def _pct(value: Any) -> str:
    return "—" if value is None else f"{100.0 * float(value):.1f} %"


def _dataset_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    splits = ((summary.get("adequacy") or {}).get("splits")) or {}
    for split in ("train", "test", "challenge"):
        s = splits.get(split)
        if not s:
            continue
        largest = s.get("largest_bag") or {}
        bearing = s.get("goal_bearing") or {}
        line = s.get("line") or {}
        gt = s.get("ground_truth") or {}
        rows.append(
            (
                f"dataset, {split}",
                f"{_num(s.get('samples'), 0)} samples, {_num(s.get('anchors'), 0)} anchors, "
                f"{_num(s.get('places'), 0)} places (1 m cells) from {_num(s.get('bags'), 0)} "
                f"bags; largest bag {_pct(largest.get('places_share'))} of places; goals ahead "
                f"{_pct(bearing.get('ahead_share'))}; distinct goals "
                f"{_pct(s.get('distinct_goals_share'))}; straight line collides "
                f"{_pct(line.get('hit_rate'))}; ground truth PCR {_num(gt.get('PCR'), 1)} %, "
                f"ISR {_num(gt.get('ISR'), 1)} %, FDE {_num(gt.get('FDE'), 3)} m",
            )
        )
    return rows


def render_figures(reports: Path) -> str:
    """The markdown table of measured figures from the JSON files under ``reports``."""
    rows: list[tuple[str, str]] = []
    rows += _dataset_rows(load_json_or_empty(reports / DATASET_SUMMARY))
    challenge = load_json_or_empty(reports / "challenge" / "challenge.json")
    if challenge:
        crit = challenge.get("criteria") or {}
        parts = ", ".join(
            f"{c.get('label', k)} {c.get('count')}"
            for k, c in sorted(crit.items())
            if isinstance(c, dict) and c.get("count") is not None
        )
        rows.append(
            (
                "challenge subset",
                f"{_num(challenge.get('subset_size'), 0)} of "
                f"{_num(challenge.get('split_size'), 0)} test samples"
                + (f" ({parts})" if parts else ""),
            )
        )
    register = load_json_or_empty(reports / "pipeline" / "register.json")
    for bag, b in sorted((register.get("bags") or {}).items()):
        ate = b.get("ate") or {}
        odo, reg = ate.get("odometry") or {}, ate.get("registered") or {}
        rows.append(
            (
                f"registration, {bag}",
                f"planar ATE odometry {_num(odo.get('xy_rmse_m'), 2)} m → registered "
                f"{_num(reg.get('xy_rmse_m'), 2)} m; ICP accepted "
                f"{_pct(b.get('icp_acceptance_rate'))} of {_num(b.get('scans'), 0)} scans"
                + (
                    f"; {_num(b.get('scans_per_s'), 1)} scans/s"
                    if b.get("scans_per_s") is not None
                    else ""
                ),
            )
        )
    mapping = load_json_or_empty(reports / "pipeline" / "map.json")
    for bag, b in sorted((mapping.get("bags") or {}).items()):
        truth = b.get("vs_truth") or {}
        if truth:
            rows.append(
                (
                    f"occupancy vs the true layout, {bag}",
                    f"precision {_num(truth.get('precision'), 2)}, recall "
                    f"{_num(truth.get('recall'), 2)}"
                    + (
                        f", true obstacle cells mapped free "
                        f"{_num(truth['true_occupied_mapped_free'], 2)}"
                        if truth.get("true_occupied_mapped_free") is not None
                        else ""
                    )
                    + " (registered poses)",
                )
            )
    label = load_json_or_empty(reports / "pipeline" / "label.json")
    for bag, b in sorted((label.get("bags") or {}).items()):
        check = b.get("own_cloud_check") or {}
        samples = b.get("samples") or {}
        rows.append(
            (
                f"labels, {bag}",
                f"train {_num(samples.get('train'), 0)}, test {_num(samples.get('test'), 0)}; "
                f"{_num(b.get('labels_per_s'), 1)} labels/s in the DAG; own-cloud check: "
                + ", ".join(f"{k} {v}" for k, v in sorted(check.items())),
            )
        )
    if not rows:
        return "No measured figures yet: run `dvc repro`, then `make readme`.\n"
    out = [
        "Generated by `drift report --readme` from `reports/dataset.json`, "
        "`reports/challenge/challenge.json` and `reports/pipeline/*.json` (this project's "
        "2-core CPU machine); do not edit by hand.",
        "",
        "| what | figure |",
        "|---|---|",
    ]
    out += [f"| {what} | {fig} |" for what, fig in rows]
    return "\n".join(out) + "\n"
