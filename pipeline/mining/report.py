"""The challenge report: ``challenge.json`` (a DVC metrics file), markdown and histograms."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.atomic import write_bytes, write_json, write_text
from pipeline.mining.metrics import CRITERIA

if TYPE_CHECKING:
    from pathlib import Path

REPORT_JSON = "challenge.json"
REPORT_MD = "challenge_report.md"
HIST_TEMPLATE = "hist_{metric}.png"
HIST_BINS = 40
UNITS = {"width_m": "m", "clutter": "fraction", "expert_jerk": "m/s³", "length_ratio": "ratio"}


def histogram_png(metric: str, values: np.ndarray, threshold: float, op: str) -> bytes:
    """A PNG histogram of one metric's finite values with its threshold drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    try:
        if len(v):
            ax.hist(v, bins=HIST_BINS, color="#4c72b0", alpha=0.85)
        ax.axvline(threshold, color="#c44e52", linestyle="--", label=f"flag if {op} {threshold:g}")
        ax.set_xlabel(f"{metric} ({UNITS.get(metric, '')})")
        ax.set_ylabel("samples")
        ax.set_title(f"{metric}: {len(v)} samples with a value")
        ax.legend(loc="upper right")
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    return buf.getvalue()


def markdown(summary: dict[str, Any], histograms: dict[str, str]) -> str:
    """The human-readable report."""
    lines = [
        "# Challenge subset",
        "",
        f"Split `{summary['split']}`: {summary['split_size']} samples; mode `{summary['mode']}`; "
        f"subset: **{summary['subset_size']}** samples ({summary['subset_pct']:.1f} %).",
        "",
        "| criterion | rule | count | % of split | no value |",
        "|---|---|---:|---:|---:|",
    ]
    for c in CRITERIA:
        s = summary["criteria"][c.metric]
        lines.append(
            f"| {c.label} | `{c.metric} {c.op} {s['threshold']:g}` | {s['count']} | "
            f"{s['pct']:.1f} | {s['missing']} |"
        )
    lines += ["", "## Overlaps (samples where both fire)", "", "| pair | count |", "|---|---:|"]
    lines += [f"| {pair.replace('&', ' & ')} | {n} |" for pair, n in summary["overlaps"].items()]
    lines += ["", "## Histograms", ""]
    lines += [f"![{m}]({name})" for m, name in histograms.items()]
    return "\n".join(lines) + "\n"


def write_report(report: Path, summary: dict[str, Any], values: dict[str, np.ndarray]) -> None:
    """Write the JSON ``report``, and beside it the markdown and one histogram per metric."""
    folder = report.parent
    histograms: dict[str, str] = {}
    for c in CRITERIA:
        name = HIST_TEMPLATE.format(metric=c.metric)
        thr = float(summary["criteria"][c.metric]["threshold"])
        png = histogram_png(c.metric, values.get(c.metric, np.empty(0)), thr, c.op)
        write_bytes(folder / name, png)
        histograms[c.metric] = name
    write_text(folder / REPORT_MD, markdown(summary, histograms))
    write_json(report, summary)
