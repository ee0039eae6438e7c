"""Selecting the challenge subset with polars: criterion expressions and their counts.

This module knows the metric columns and the thresholds, not where a dataset lives;
the command layer hands it a lazy scan of the split's shards.
"""

from __future__ import annotations

from itertools import combinations
from typing import TYPE_CHECKING, Any

import polars as pl

from pipeline.mining.metrics import CRITERIA, METRICS, ChallengeThresholds, Mode

if TYPE_CHECKING:
    from collections.abc import Mapping


def criterion_exprs(th: ChallengeThresholds) -> dict[str, pl.Expr]:
    """One boolean expression per criterion; a null or NaN metric never fires."""
    out: dict[str, pl.Expr] = {}
    for c in CRITERIA:
        col = pl.col(c.metric).cast(pl.Float64)
        thr = th.threshold(c.metric)
        fired = (col < thr) if c.op == "<" else (col > thr)
        out[c.metric] = (fired & col.is_not_nan()).fill_null(False)
    return out


def subset_expr(th: ChallengeThresholds, mode: str | None = None) -> pl.Expr:
    """The challenge predicate: the criteria combined by ``mode`` (default ``th.mode``)."""
    exprs = list(criterion_exprs(th).values())
    combine = pl.any_horizontal if (mode or th.mode) == Mode.ANY else pl.all_horizontal
    return combine(exprs)


def _pct(n: int, total: int) -> float:
    return round(100.0 * n / total, 3) if total else 0.0


def summarize(lf: pl.LazyFrame, th: ChallengeThresholds) -> dict[str, Any]:
    """Counts, percentages and pairwise overlaps of the criteria over ``lf`` (one pass).

    Returns:
        A JSON-able dict: ``split_size``, ``subset_size``, ``subset_pct``, ``mode``,
        ``thresholds``, ``criteria`` (per metric: op, threshold, count, pct, missing)
        and ``overlaps`` (``"a&b"``: count of samples where both fire).
    """
    exprs = criterion_exprs(th)
    aggs: list[pl.Expr] = [pl.len().alias("__n"), subset_expr(th).sum().alias("__subset")]
    for name, e in exprs.items():
        aggs.append(e.sum().alias(f"fire:{name}"))
        aggs.append(
            (pl.col(name).is_null() | pl.col(name).cast(pl.Float64).is_nan())
            .sum()
            .alias(f"missing:{name}")
        )
    pairs = list(combinations(exprs, 2))
    aggs.extend((exprs[a] & exprs[b]).sum().alias(f"both:{a}&{b}") for a, b in pairs)
    row: Mapping[str, Any] = lf.select(aggs).collect().row(0, named=True)
    total = int(row["__n"])
    criteria: dict[str, Any] = {}
    for c in CRITERIA:
        n = int(row[f"fire:{c.metric}"] or 0)
        criteria[c.metric] = {
            "label": c.label,
            "op": c.op,
            "threshold": th.threshold(c.metric),
            "count": n,
            "pct": _pct(n, total),
            "missing": int(row[f"missing:{c.metric}"] or 0),
        }
    overlaps = {f"{a}&{b}": int(row[f"both:{a}&{b}"] or 0) for a, b in pairs}
    subset = int(row["__subset"] or 0)
    return {
        "split": th.split,
        "split_size": total,
        "subset_size": subset,
        "subset_pct": _pct(subset, total),
        "mode": th.mode,
        "thresholds": {m: th.threshold(m) for m in METRICS},
        "criteria": criteria,
        "overlaps": overlaps,
    }
