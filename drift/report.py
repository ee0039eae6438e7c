"""``drift report``: the paper's Table I, its plots and the README block, from ``runs/``.

Inputs are what ``drift eval`` writes for every run::

    runs/<run>/eval_test/metrics.json        # keys: model, ablate, split, n, FDE, LF, ...
    runs/<run>/eval_test/per_sample.parquet  # sample_id, fde, collided, success, jerk, lf
    runs/<run>/eval_challenge/...

Outputs (under ``--out``, default ``reports/``)::

    results.md                          # one table per split, rows in the paper's order
    results.json                        # the same numbers, machine-readable
    metrics/<split>/<row>.json          # ISR, PCR, FDE, Jerk, PCR_line_hits: `dvc metrics show`
    plots/success_vs_fde_<split>.csv    # success rate (%) vs FDE threshold, one column per row
    plots/success_vs_fde.png            # the docking figure, both splits
    plots/fde_jerk.json                 # the FDE-Jerk trade-off, one record per row and split
    plots/fde_jerk.png                  # the same scatter with labelled points
    plots/trajectories_<split>.png      # Fig. 3 style grid: every checkpoint on the same samples

The tables are generated, never typed: ``--readme`` pastes them between the
``<!-- results:start -->`` and ``<!-- results:end -->`` markers of README.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.parquet as pq
import typer

from pipeline.atomic import write_json, write_text
from pipeline.cliutil import handle_errors, info, warn
from pipeline.config import DEFAULT_PARAMS, from_section, section
from pipeline.errors import (
    BagFormatError,
    InputNotFoundError,
    MissingDataError,
    ValidationError,
)

if TYPE_CHECKING:
    from collections.abc import Sequence

SPLITS = ("test", "challenge")
#: splits read for the diagnostics table only (train: memorising vs not seeing)
DIAGNOSTIC_SPLITS = ("train",)
README_START = "<!-- results:start -->"
README_END = "<!-- results:end -->"
#: Keys every metrics.json must hold for a table row.
REQUIRED_KEYS = ("model", "split", "n", "FDE", "LF", "Jerk", "jerk_dt", "PCR", "ISR", "latency_s")
PER_SAMPLE_COLUMNS = ("sample_id", "fde", "collided")


@dataclasses.dataclass(frozen=True)
class Method:
    """One row of Table I: a model, optionally with one ablation."""

    model: str
    ablate: str | None
    label: str
    #: an evaluation variant of the same checkpoint (``scene_shuffled``), not a new model
    variant: str | None = None

    @property
    def slug(self) -> str:
        """A file- and column-safe key, e.g. ``drift_wo_gnn``, ``drift_scene_shuffled``."""
        base = self.model if self.ablate is None else f"{self.model}_wo_{self.ablate}"
        return base if self.variant is None else f"{base}_{self.variant}"


#: The paper's row order (Table I): baselines, then DRIFT and its ablations.
METHODS: tuple[Method, ...] = (
    Method("bc", None, "BC"),
    Method("cvae", None, "CVAE"),
    Method("s2tnet", None, "S2TNet"),
    Method("dtg", None, "DTG"),
    Method("drift", None, "DRIFT"),
    Method("drift", "gnn", "DRIFT w/o GNN"),
    Method("drift", "gtgru", "DRIFT w/o GTGRU (U-Net)"),
    Method("drift", "attention", "DRIFT w/o attention"),
    # the DRIFT checkpoint with every sample's cloud swapped for another anchor's: how
    # much of DRIFT's score comes from reading the scene (`drift eval --shuffle-scenes`)
    Method("drift", None, "DRIFT, scenes shuffled", "scene_shuffled"),
    # not in the paper: plans bent away from the planner's own obstacle points
    # (`drift eval --refine`), and the straight line to the goal refined the same way,
    # the reference a learned planner must beat (`drift eval line --refine`)
    Method("drift", None, "DRIFT + collision refinement", "refined"),
    Method("line", None, "Straight line + collision refinement", "refined"),
    # the refined DRIFT planned with another anchor's cloud: the refinement reads the
    # scene it is given, so its avoidance should vanish here
    Method("drift", None, "DRIFT + refinement, scenes shuffled", "refined_scene_shuffled"),
)


@dataclasses.dataclass
class ReportConfig:
    """The ``report`` section of params.yaml."""

    runs: str = "runs"
    out: str = "reports"
    readme: str = "README.md"
    #: shards directory for the trajectory grid
    dataset: str = "dataset"
    #: success-vs-FDE curve: thresholds step, step*2, ..., fde_max_m (metres)
    fde_step_m: float = 0.05
    fde_max_m: float = 2.0
    #: trajectory grid: how many samples (rows), from which split, which seed
    grid_samples: int = 4
    grid_split: str = "challenge"
    grid_seed: int = 0
    #: sampler used for the grid's stochastic planners (None steps = the planner's default)
    grid_sampler: str = "ddim"
    grid_steps: int | None = None


@dataclasses.dataclass
class RunResult:
    """One evaluated (run, split): its metrics.json and where its files are."""

    method: Method
    split: str
    metrics: dict[str, Any]
    run_dir: Path
    eval_dir: Path

    @property
    def per_sample_path(self) -> Path:
        return self.eval_dir / "per_sample.parquet"


def method_for(model: str, ablate: str | None, variant: str | None = None) -> Method:
    """The Table I row of ``model``/``ablate``/``variant`` (an unknown one gets its own label)."""
    ablate = ablate or None
    variant = variant or None
    for m in METHODS:
        if m.model == model and m.ablate == ablate and m.variant == variant:
            return m
    label = model if ablate is None else f"{model} w/o {ablate}"
    return Method(model, ablate, label if variant is None else f"{label}, {variant}", variant)


def _read_metrics(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise BagFormatError(
            f"{path}: not valid JSON ({err.msg}); re-run `drift eval` for this run"
        ) from err
    if not isinstance(data, dict):
        raise BagFormatError(f"{path}: expected a JSON object; re-run `drift eval` for this run")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise MissingDataError(
            f"{path}: missing key(s) {', '.join(missing)}; it was not written by this "
            "version of `drift eval`, re-run it"
        )
    return data


def collect_runs(runs_dir: Path) -> list[RunResult]:
    """Every ``runs_dir/*/eval_<split>/metrics.json``, one per (method, split).

    Raises:
        InputNotFoundError: ``runs_dir`` is missing or holds no evaluated run.
        ValidationError: two runs evaluate the same method on the same split.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise InputNotFoundError(
            f"{runs_dir}: runs folder not found; train and evaluate first (`dvc repro`, or "
            "`drift train` then `drift eval`), or pass the folder that holds the runs"
        )
    results: list[RunResult] = []
    seen: dict[tuple[str, str], Path] = {}
    for split in (*SPLITS, *DIAGNOSTIC_SPLITS):
        for path in sorted(runs_dir.glob(f"*/eval_{split}/metrics.json")):
            metrics = _read_metrics(path)
            if metrics["split"] != split:
                raise ValidationError(
                    f"{path}: says split '{metrics['split']}' but lies in eval_{split}/; "
                    "re-run `drift eval` with the matching --split and --out"
                )
            method = method_for(
                str(metrics["model"]), metrics.get("ablate"), metrics.get("variant")
            )
            key = (method.slug, split)
            if key in seen:
                raise ValidationError(
                    f"{path}: {method.label} on {split} is already given by {seen[key]}; "
                    "remove or rename one of the two runs"
                )
            seen[key] = path
            run_dir = path.parent.parent
            summary = _train_summary(run_dir)
            if "samples_per_s" in summary:
                metrics = {**metrics, "train_samples_per_s": summary["samples_per_s"]}
            results.append(RunResult(method, split, metrics, run_dir, path.parent))
    if not results:
        raise InputNotFoundError(
            f"{runs_dir}: no */eval_test/metrics.json or */eval_challenge/metrics.json; "
            "run `drift eval RUN/ SHARDS --split test --out RUN/eval_test/metrics.json` first"
        )
    return results


def ordered(results: Sequence[RunResult], split: str) -> list[RunResult]:
    """The rows of one split in the paper's order; unknown methods last, by label."""
    rank = {m.slug: i for i, m in enumerate(METHODS)}
    rows = [r for r in results if r.split == split]
    return sorted(rows, key=lambda r: (rank.get(r.method.slug, len(METHODS)), r.method.label))


# --------------------------------------------------------------------------- tables

#: (header, metrics key, digits, direction) of the numeric columns; direction picks the
#: best value to bold: "max", "min", or "100" (closest to 100 %).
COLUMNS: tuple[tuple[str, str, int, str], ...] = (
    ("ISR (%) ↑", "ISR", 2, "max"),
    ("PCR (%) ↓", "PCR", 2, "min"),
    ("LF (%) →100", "LF", 2, "100"),
    ("FDE (m) ↓", "FDE", 3, "min"),
    ("Jerk (m/s³) ↓", "Jerk", 2, "min"),
    ("Latency (s) ↓", "latency_s", 3, "min"),
    ("PCR line hits (%) ↓", "PCR_line_hits", 1, "min"),
    ("PCR line clear (%) ↓", "PCR_line_clear", 1, "min"),
)

#: (header, split, metrics key, digits) of the diagnostics table: does a row use the scene?
DIAGNOSTICS: tuple[tuple[str, str, str, int], ...] = (
    ("encoder visibility, test (%)", "test", "encoder_visibility", 1),
    ("plan spread, test (m)", "test", "plan_spread_m", 3),
    ("PCR line hits, test (%)", "test", "PCR_line_hits", 1),
    ("ISR, train (%)", "train", "ISR", 2),
    ("PCR, train (%)", "train", "PCR", 2),
    ("PCR line hits, train (%)", "train", "PCR_line_hits", 1),
    ("FDE, train (m)", "train", "FDE", 3),
    ("training samples/s", "test", "train_samples_per_s", 1),
)


def _fmt(value: Any, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{float(value):.{digits}f}"


def _best(values: list[str], direction: str) -> set[str]:
    nums = [(float(v), v) for v in values if v != "—"]
    if not nums:
        return set()
    if direction == "max":
        target = max(n for n, _ in nums)
        return {v for n, v in nums if n == target}
    if direction == "min":
        target = min(n for n, _ in nums)
        return {v for n, v in nums if n == target}
    target = min(abs(n - 100.0) for n, _ in nums)
    return {v for n, v in nums if abs(n - 100.0) == target}


def _sampler(metrics: dict[str, Any]) -> str:
    sampler = metrics.get("sampler")
    if not sampler or sampler == "none":
        return "—"
    steps = metrics.get("steps")
    return f"{sampler} × {steps}" if steps else str(sampler)


def _unique(rows: Sequence[RunResult], key: str) -> Any:
    values = {json.dumps(r.metrics.get(key)) for r in rows}
    return rows[0].metrics.get(key) if len(values) == 1 else None


def _device(metrics: dict[str, Any]) -> str:
    device = metrics.get("latency_device") or "unknown device"
    threads = metrics.get("latency_threads")
    if threads:
        return f"{device}, {threads} thread{'s' if int(threads) != 1 else ''}"
    return str(device)


def render_table(rows: Sequence[RunResult], split: str) -> str:
    """One split's Table I as GitHub markdown (best value per column in bold).

    Jerk's dt and the latency device go into the header when every row shares
    them, otherwise into each cell, so a number is never shown without them.
    """
    if not rows:
        return f"### {split.capitalize()} split\n\nNo evaluated run for this split.\n"
    dt = _unique(rows, "jerk_dt")
    device = _device(rows[0].metrics) if len({_device(r.metrics) for r in rows}) == 1 else None
    headers = ["Method"]
    for header, key, _, _ in COLUMNS:
        if key == "Jerk" and dt is not None:
            header = f"Jerk (m/s³, dt = {dt} s) ↓"
        if key == "latency_s" and device is not None:
            header = f"Latency (s, {device}) ↓"
        headers.append(header)
    headers.append("Sampler")
    cells: list[list[str]] = []
    for r in rows:
        line = [r.method.label]
        for _, key, digits, _ in COLUMNS:
            text = _fmt(r.metrics.get(key), digits)
            if key == "Jerk" and dt is None and text != "—":
                text += f" (dt {r.metrics.get('jerk_dt')} s)"
            if key == "latency_s" and device is None and text != "—":
                text += f" ({_device(r.metrics)})"
            line.append(text)
        line.append(_sampler(r.metrics))
        cells.append(line)
    for c, (_, _, _, direction) in enumerate(COLUMNS, start=1):
        # compare the printed numbers, so a bolded tie is a tie the reader can see
        numbers = [row[c].split(" ")[0] for row in cells]
        best = _best(numbers, direction)
        for row, num in zip(cells, numbers, strict=True):
            if num in best:
                row[c] = row[c].replace(num, f"**{num}**", 1)
    ns = sorted({int(r.metrics["n"]) for r in rows})
    n_text = f"n = {ns[0]}" if len(ns) == 1 else "n = " + "/".join(str(n) for n in ns)
    out = [f"### {split.capitalize()} split ({n_text} samples)", ""]
    out.append("| " + " | ".join(headers) + " |")
    out.append("|" + "---|" + "---:|" * len(COLUMNS) + "---|")
    out.extend("| " + " | ".join(line) + " |" for line in cells)
    # variants (the shuffled-scene row) are diagnostics: not listed when absent
    missing = [
        m.label
        for m in METHODS
        if m.variant is None and m.slug not in {r.method.slug for r in rows}
    ]
    if missing:
        out.extend(["", f"Not evaluated on this split: {', '.join(missing)}."])
    return "\n".join(out) + "\n"


def _train_summary(run_dir: Path) -> dict[str, Any]:
    """``RUN/train_summary.json`` (written by ``drift train``), or {} when absent."""
    from drift.figures import load_json_or_empty

    # drift.train.SUMMARY_FILE; not imported, so tables without the grid need no torch
    return load_json_or_empty(run_dir / "train_summary.json")


def render_diagnostics(results: Sequence[RunResult]) -> str:
    """Whether each row uses the scene: encoder visibility, plan spread, and train beside
    test (a row that fits train and not test memorises; one that fails both does not see)."""
    by: dict[tuple[str, str], dict[str, Any]] = {
        (r.method.slug, r.split): r.metrics for r in results
    }
    rows = ordered(results, "test") or ordered(results, "train")
    if not rows:
        return ""
    line_pcr = next((r.metrics.get("line_PCR") for r in rows if r.metrics.get("line_PCR")), None)
    out = ["### Diagnostics: does a planner use the scene?", ""]
    out.append("| Method | " + " | ".join(h for h, _, _, _ in DIAGNOSTICS) + " |")
    out.append("|---|" + "---:|" * len(DIAGNOSTICS))
    for r in rows:
        cells = [
            _fmt(by.get((r.method.slug, split), {}).get(key), d) for _, split, key, d in DIAGNOSTICS
        ]
        out.append(f"| {r.method.label} | " + " | ".join(cells) + " |")
    note = (
        "Encoder visibility: share of the test samples whose straight line to the goal "
        "collides and whose first hit lies within 0.5 m of an encoder node. Plan spread: "
        "mean distance between two plans of a sample under two sampler seeds. Train: a "
        "fixed subset of the train split (`eval.train_max_samples`). Training samples/s: "
        "from the run's train_summary.json (device and threads there)."
    )
    if line_pcr is not None:
        note += f" The straight line itself collides in {float(line_pcr):.1f} % of test samples."
    return "\n".join([*out, "", note]) + "\n"


def render_markdown(results: Sequence[RunResult]) -> str:
    """Both tables, the diagnostics and the legend, as pasted into results.md and README.md."""
    parts = [render_table(ordered(results, split), split) for split in SPLITS]
    diag = render_diagnostics(results)
    if diag:
        parts.append(diag)
    legend = (
        "ISR: collision-free and FDE below `metrics.success_fde_m` (default 0.5 m); "
        "PCR: path within the collision radius of an obstacle point; "
        "LF: 100 · predicted / ground-truth length (origin included); "
        "FDE: final waypoint to the local goal; Jerk: mean ‖Δ³w‖/dt³ with the origin "
        "prepended; Latency: median wall-clock of one batch-1 plan (encoder and every "
        "sampler step); PCR line hits / line clear: PCR on the samples where the straight "
        "line to the goal collides / does not. Generated by `drift report` from "
        "`runs/*/eval_*/metrics.json`; do not edit by hand."
    )
    return "\n".join(parts) + "\n" + legend + "\n"


def results_json(results: Sequence[RunResult]) -> dict[str, Any]:
    """``{split: {slug: {label, run, metric...}}}`` in table order."""
    out: dict[str, Any] = {}
    for split in (*SPLITS, *DIAGNOSTIC_SPLITS):
        rows: dict[str, Any] = {}
        for r in ordered(results, split):
            entry = {"label": r.method.label, "run": r.run_dir.name}
            entry.update({k: v for k, v in r.metrics.items() if k not in ("split",)})
            rows[r.method.slug] = entry
        out[split] = rows
    return out


# the figures `dvc metrics show` lists: one file per (split, row), so that its table has a
# line per row and a column per figure (the full metrics stay in results.json)
HEADLINE = ("ISR", "PCR", "FDE", "Jerk", "PCR_line_hits")


def write_headline(results: Sequence[RunResult], folder: Path) -> list[Path]:
    """Write ``folder/<split>/<row>.json`` with the :data:`HEADLINE` figures of each row."""
    written = []
    for split in SPLITS:
        for r in ordered(results, split):
            path = folder / split / f"{r.method.slug}.json"
            write_json(path, {k: r.metrics[k] for k in HEADLINE if k in r.metrics})
            written.append(path)
    return written


def results_from_json(path: Path) -> list[RunResult]:
    """The rows of a ``results.json`` written by :func:`results_json`, as RunResults.

    ``render_markdown(results_from_json(p))`` is the block ``drift report`` pasted, so the
    README can be checked against the committed JSON without the runs folder.
    """
    data = json.loads(Path(path).read_text())
    out: list[RunResult] = []
    for split, rows in data.items():
        for entry in rows.values():
            metrics = {k: v for k, v in entry.items() if k not in ("label", "run")}
            metrics["split"] = split
            method = method_for(
                str(metrics["model"]), metrics.get("ablate"), metrics.get("variant")
            )
            run_dir = Path(path).parent / str(entry.get("run", method.slug))
            out.append(RunResult(method, split, metrics, run_dir, run_dir / f"eval_{split}"))
    return out


def update_readme(
    readme: Path, block: str, start: str = README_START, end: str = README_END
) -> None:
    """Replace the text between the ``start``/``end`` markers of ``readme`` by ``block``.

    A README without the markers gets a ``## Results`` section with them at the end.

    Raises:
        InputNotFoundError: ``readme`` does not exist.
        ValidationError: the markers are there but out of order or repeated.
    """
    if not readme.exists():
        raise InputNotFoundError(f"{readme}: README not found; pass --readme-path")
    text = readme.read_text()
    starts, ends = text.count(start), text.count(end)
    if starts == 0 and ends == 0:
        text = text.rstrip("\n") + f"\n\n## Results\n\n{start}\n{end}\n"
    elif starts != 1 or ends != 1 or text.index(start) > text.index(end):
        raise ValidationError(
            f"{readme}: expected one '{start}' followed by one '{end}'; "
            "fix the markers by hand, then re-run `drift report --readme`"
        )
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    write_text(readme, f"{head}{start}\n{block.strip()}\n{end}{tail}")


def readme_block(readme: Path, start: str = README_START, end: str = README_END) -> str | None:
    """The text between the markers of ``readme`` (stripped), or None without markers."""
    text = Path(readme).read_text()
    if start not in text or end not in text:
        return None
    return text.split(start, 1)[1].split(end, 1)[0].strip()


# --------------------------------------------------------------------------- plots


def thresholds(cfg: ReportConfig) -> np.ndarray:
    """FDE thresholds (m) of the success curve: step, 2·step, ..., max."""
    if cfg.fde_step_m <= 0 or cfg.fde_max_m < cfg.fde_step_m:
        raise ValidationError(
            f"report: fde_step_m={cfg.fde_step_m}, fde_max_m={cfg.fde_max_m}; need "
            "0 < fde_step_m <= fde_max_m in params.yaml"
        )
    count = round(cfg.fde_max_m / cfg.fde_step_m)
    return np.round(np.arange(1, count + 1) * cfg.fde_step_m, 6)


def read_per_sample(path: Path) -> dict[str, np.ndarray]:
    """``fde`` and ``collided`` columns of a per_sample.parquet."""
    if not path.exists():
        raise InputNotFoundError(
            f"{path}: per-sample results not found; re-run `drift eval` for this run"
        )
    table = pq.read_table(path)
    missing = [c for c in PER_SAMPLE_COLUMNS if c not in table.column_names]
    if missing:
        raise MissingDataError(
            f"{path}: missing column(s) {', '.join(missing)}; re-run `drift eval` for this run"
        )
    return {
        "sample_id": np.asarray(table.column("sample_id").to_pylist(), dtype=object),
        "fde": table.column("fde").to_numpy().astype(np.float64),
        "collided": table.column("collided").to_numpy().astype(bool),
    }


def success_curve(fde: np.ndarray, collided: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """Success rate (%) at each threshold: collision-free and FDE < threshold.

    At the ISR threshold (0.5 m) this equals ISR, so the curve and the table agree.
    """
    if fde.size == 0:
        return np.full(thr.shape, np.nan)
    ok = (fde[None, :] < thr[:, None]) & ~collided[None, :]
    rate: np.ndarray = 100.0 * ok.mean(axis=1)
    return rate


def write_success_plots(
    results: Sequence[RunResult], cfg: ReportConfig, plots: Path
) -> dict[str, dict[str, np.ndarray]]:
    """One CSV per split (threshold_m + one column per method) and the PNG; returns curves."""
    thr = thresholds(cfg)
    curves: dict[str, dict[str, np.ndarray]] = {}
    for split in SPLITS:
        rows = ordered(results, split)
        if not rows:
            continue
        curves[split] = {}
        for r in rows:
            ps = read_per_sample(r.per_sample_path)
            curves[split][r.method.slug] = success_curve(ps["fde"], ps["collided"], thr)
        slugs = list(curves[split])
        lines = [",".join(["threshold_m", *slugs])]
        for i, t in enumerate(thr):
            lines.append(",".join([f"{t:g}", *(f"{curves[split][s][i]:.4f}" for s in slugs)]))
        write_text(plots / f"success_vs_fde_{split}.csv", "\n".join(lines) + "\n")
    _plot_success_png(curves, thr, results, plots / "success_vs_fde.png")
    return curves


def _labels(results: Sequence[RunResult]) -> dict[str, str]:
    return {r.method.slug: r.method.label for r in results}


def _plot_success_png(
    curves: dict[str, dict[str, np.ndarray]],
    thr: np.ndarray,
    results: Sequence[RunResult],
    path: Path,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = _labels(results)
    fig, axes = plt.subplots(1, len(curves), figsize=(5.5 * len(curves), 4), squeeze=False)
    for ax, (split, by_method) in zip(axes[0], curves.items(), strict=True):
        for slug, values in by_method.items():
            ax.plot(thr, values, marker=".", label=labels[slug])
        ax.set_xlabel("FDE threshold (m)")
        ax.set_ylabel("success rate (%)")
        ax.set_title(f"Docking: collision-free and FDE < threshold, {split}", fontsize=9)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    _save_png(fig, path)
    plt.close(fig)


def _save_png(fig: Any, path: Path) -> None:
    from pipeline.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def write_tradeoff_plots(results: Sequence[RunResult], plots: Path) -> list[dict[str, Any]]:
    """``fde_jerk.json`` (records: method, split, FDE, Jerk) and a labelled PNG."""
    records: list[dict[str, Any]] = [
        {
            "method": r.method.label,
            "slug": r.method.slug,
            "split": r.split,
            "FDE": float(r.metrics["FDE"]),
            "Jerk": float(r.metrics["Jerk"]),
        }
        for split in SPLITS
        for r in ordered(results, split)
    ]
    write_json(plots / "fde_jerk.json", records)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = [s for s in SPLITS if any(rec["split"] == s for rec in records)]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.5 * len(splits), 4), squeeze=False)
    for ax, split in zip(axes[0], splits, strict=True):
        for rec in (r for r in records if r["split"] == split):
            ax.scatter(rec["FDE"], rec["Jerk"], s=30)
            ax.annotate(rec["method"], (rec["FDE"], rec["Jerk"]), fontsize=7)
        dt = _unique(ordered(results, split), "jerk_dt")
        values = [(float(r["FDE"]), float(r["Jerk"])) for r in records if r["split"] == split]
        # the interesting rows differ by centimetres and by orders of magnitude in jerk
        if all(f > 0 and j > 0 for f, j in values):
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlabel("FDE (m)")
        ax.set_ylabel(f"Jerk (m/s³, dt = {dt} s)" if dt is not None else "Jerk (m/s³)")
        ax.set_title(f"Precision vs smoothness, {split} (lower-left is better)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save_png(fig, plots / "fde_jerk.png")
    plt.close(fig)
    return records


# --------------------------------------------------------------------------- trajectory grid


def grid_indices(n_rows: int, n_samples: int) -> list[int]:
    """``n_samples`` row indices spread evenly over a split of ``n_rows`` (deterministic)."""
    n = max(0, min(n_samples, n_rows))
    if n == 0:
        return []
    return sorted({int(i) for i in np.linspace(0, n_rows - 1, n).round()})


def write_trajectory_grid(
    results: Sequence[RunResult], cfg: ReportConfig, plots: Path
) -> Path | None:
    """Fig. 3 style: rows = the same ``grid_samples`` samples, columns = every checkpoint.

    Each run folder is a checkpoint (``drift train --out runs/NAME``). Stochastic planners
    are sampled with ``grid_sampler``/``grid_steps`` and a generator seeded by
    ``grid_seed``, so the figure is reproducible. Returns None (with a warning) when the
    dataset is absent, since the tables do not need it.

    Raises:
        drift.errors.DataNotFoundError: a run folder holds no checkpoint.
        drift.errors.CheckpointError: a checkpoint does not load.
    """
    dataset = Path(cfg.dataset)
    if not (dataset / cfg.grid_split).is_dir():
        warn(
            f"{dataset / cfg.grid_split}: not found, so no trajectory grid; pass --dataset "
            "SHARDS (or --no-grid to skip it on purpose)"
        )
        return None
    import torch

    from drift.data import ShardDataset, collate
    from drift.errors import DataNotFoundError
    from drift.evaluate import data_config_for
    from drift.metrics import MetricsConfig
    from drift.models.registry import planner_from_checkpoint

    runs: dict[str, RunResult] = {}
    for r in ordered(results, cfg.grid_split) or ordered(results, SPLITS[0]):
        if r.method.variant is None:  # a variant re-scores a checkpoint already drawn
            runs.setdefault(r.method.slug, r)
    if not runs:
        return None
    fields = {f.name for f in dataclasses.fields(MetricsConfig)}
    columns: list[tuple[str, np.ndarray]] = []
    rows: list[dict[str, Any]] = []
    for slug, r in runs.items():
        try:
            planner, meta = planner_from_checkpoint(r.run_dir)
        except DataNotFoundError as err:
            raise DataNotFoundError(
                f"{err}; the trajectory grid plans with every run's checkpoint "
                "(pass --no-grid for the tables and curves alone)"
            ) from err
        # the obstacle band the run was trained and scored with (its robot's)
        saved = meta.get("metrics_config") or {}
        mcfg = MetricsConfig(**{k: v for k, v in saved.items() if k in fields})
        ds = ShardDataset(dataset, cfg.grid_split, data_config_for(meta, mcfg))
        idx = grid_indices(len(ds), cfg.grid_samples)
        if not idx:
            raise MissingDataError(f"{dataset / cfg.grid_split}: no rows to draw the grid from")
        items = [ds[i] for i in idx]
        if not rows:
            rows = items
        gen = torch.Generator().manual_seed(cfg.grid_seed)
        with torch.no_grad():
            pred = planner.sample(
                collate(items), sampler=cfg.grid_sampler, steps=cfg.grid_steps, generator=gen
            )
        columns.append((_labels(results)[slug], pred.numpy()))
    path = plots / f"trajectories_{cfg.grid_split}.png"
    _plot_grid(rows, columns, path)
    return path


def _plot_grid(
    rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, np.ndarray]], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drift.evaluate import frame_axes

    n_r, n_c = len(rows), len(columns)
    fig, axes = plt.subplots(n_r, n_c, figsize=(2.6 * n_c, 2.6 * n_r), squeeze=False)
    for i, row in enumerate(rows):
        pts, gt, goal = row["points"], row["traj"], row["goal"]
        # one extent per row, so the methods are compared at the same scale
        every = np.concatenate([gt, goal[None], *(pred[i] for _, pred in columns)])
        lo, hi = np.minimum(every.min(axis=0), 0.0), np.maximum(every.max(axis=0), 0.0)
        half = max(3.0, float((hi - lo).max()) / 2 + 1.5)
        centre = (lo + hi) / 2
        near = np.all(np.abs(pts[:, :2] - centre) < half, axis=1)
        for j, (label, pred) in enumerate(columns):
            ax = axes[i, j]
            plan = pred[i]
            ax.scatter(pts[near, 0], pts[near, 1], s=0.8, c="#888888", linewidths=0)
            ax.plot(*np.vstack([[0, 0], gt]).T, color="#aaaaaa", lw=3, alpha=0.8)
            ax.plot(*np.vstack([[0, 0], plan]).T, color="#2b1d4e", lw=1.3, marker=".", ms=2.5)
            ax.plot(goal[0], goal[1], "*", color="#d62728", ms=7)
            # one square frame per row around the origin, GT, goal and every plan
            frame_axes(ax, every, pad_m=1.5)
            ax.tick_params(labelsize=5)
            if i == 0:
                ax.set_title(label, fontsize=8)
            if j == 0:
                ax.set_ylabel(str(row["sample_id"]), fontsize=6)
    fig.suptitle("Plans (dark) vs ground truth (light grey) on the same samples", fontsize=9)
    fig.tight_layout()
    _save_png(fig, path)
    plt.close(fig)


# --------------------------------------------------------------------------- driver


@dataclasses.dataclass
class ReportOutputs:
    """What ``write_report`` wrote."""

    markdown: Path
    json: Path
    plots: list[Path]
    rows: int


def write_report(cfg: ReportConfig, *, readme: bool = False, grid: bool = True) -> ReportOutputs:
    """Collect the runs and write tables, JSON and plots (and the README block).

    ``grid`` draws the trajectory comparison grid, which needs the checkpoints and
    the dataset; without the dataset it is skipped with a warning.
    """
    results = collect_runs(Path(cfg.runs))
    out = Path(cfg.out)
    plots = out / "plots"
    markdown = render_markdown(results)
    write_text(out / "results.md", "# Results (Table I)\n\n" + markdown)
    # not write_json: that sorts keys, and the rows should keep the table's order
    write_text(out / "results.json", json.dumps(results_json(results), indent=2) + "\n")
    write_success_plots(results, cfg, plots)
    write_tradeoff_plots(results, plots)
    written = write_headline(results, out / "metrics")
    written += [plots / f"success_vs_fde_{s}.csv" for s in SPLITS if ordered(results, s)]
    written += [plots / "success_vs_fde.png", plots / "fde_jerk.json", plots / "fde_jerk.png"]
    if grid:
        png = write_trajectory_grid(results, cfg, plots)
        if png is not None:
            written.append(png)
    from drift.figures import FIGURES_END, FIGURES_START, render_figures, write_dataset_summary

    write_dataset_summary(Path(cfg.dataset), out)
    figures = render_figures(out)
    write_text(out / "figures.md", "# Measured figures\n\n" + figures)
    if readme:
        update_readme(Path(cfg.readme), markdown)
        update_readme(Path(cfg.readme), figures, FIGURES_START, FIGURES_END)
    return ReportOutputs(out / "results.md", out / "results.json", written, len(results))


def register(app: typer.Typer) -> None:
    """Add the ``report`` command to ``app``."""

    @app.command("report")
    @handle_errors
    def report_cmd(
        runs: Path | None = typer.Argument(
            None,
            help="Folder of runs, each with eval_test/ and eval_challenge/ (default: report.runs).",
        ),
        out: Path | None = typer.Option(
            None, "--out", help="Output folder (default: report.out, reports/)."
        ),
        readme: bool = typer.Option(
            False, "--readme", help="Also paste the tables into the README's results block."
        ),
        readme_path: Path | None = typer.Option(
            None, "--readme-path", help="README to paste into (default: report.readme)."
        ),
        dataset: Path | None = typer.Option(
            None, "--dataset", help="Shards for the trajectory grid (default: report.dataset)."
        ),
        grid: bool = typer.Option(
            True, "--grid/--no-grid", help="Draw the trajectory grid (needs checkpoints)."
        ),
        params: Path = typer.Option(DEFAULT_PARAMS, "--params", help="params.yaml to read."),
    ) -> None:
        """Write reports/results.md + results.json + plots from every evaluated run."""
        # the default params file may be absent (all defaults); an explicit one must exist
        missing_default = params == DEFAULT_PARAMS and not params.exists()
        cfg = from_section(
            ReportConfig,
            section("report", None if missing_default else params),
            runs=str(runs) if runs else None,
            out=str(out) if out else None,
            readme=str(readme_path) if readme_path else None,
            dataset=str(dataset) if dataset else None,
        )
        result = write_report(cfg, readme=readme, grid=grid)
        info(f"{result.rows} results -> {result.markdown}, {result.json}")
        for p in result.plots:
            info(f"  plot {p}")
        if readme:
            info(f"tables pasted into {cfg.readme}")

    _ = report_cmd


__all__ = [
    "METHODS",
    "Method",
    "ReportConfig",
    "RunResult",
    "collect_runs",
    "register",
    "render_markdown",
    "render_table",
    "success_curve",
    "update_readme",
    "write_report",
    "write_trajectory_grid",
]
