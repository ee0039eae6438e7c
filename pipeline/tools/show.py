"""``drift-data show``: a bird's-eye PNG of one sample in its local frame."""

from __future__ import annotations

import io
import math
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.parquet as pq

from pipeline.errors import MissingDataError
from pipeline.mining.metrics import CRITERIA, ChallengeThresholds
from pipeline.tools import dataset as ds

if TYPE_CHECKING:
    from pathlib import Path

FRAME_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c")  # newest, previous, oldest scan
FRAME_NAMES = ("scan t (newest)", "scan t-1", "scan t-2")
POINT_SIZE = 1.0
LEGEND_POINT_SIZE = 20.0
FIGSIZE_IN = (7.0, 7.0)
DPI = 110
# The view covers the crop radius of the cloud, grown to show every path and goal.
VIEW_MARGIN_M = 2.0


def find_sample(root: Path, sample_id: str) -> tuple[str, dict[str, Any]]:
    """The split and the row (as python values) of ``sample_id``."""
    root = ds.require_dataset(root)
    for split in ds.SPLITS:
        for path in ds.split_files(root, split):
            ds.check_shard(path)
            t = pq.read_table(path, filters=[("sample_id", "=", sample_id)])
            if t.num_rows:
                return split, t.slice(0, 1).to_pylist()[0]
    raise MissingDataError(
        f"{root}: no sample '{sample_id}' in any split; list them with "
        f"'drift-data stats {root} --ids [--split test]'"
    )


def sample_ids(root: Path, split: str | None = None) -> list[str]:
    """The sample ids of ``split`` (every split when None), in shard order."""
    root = ds.require_dataset(root)
    splits = ds.SPLITS if split is None else (split,)
    files = [
        f
        for s in splits
        for f in (ds.split_files(root, s) if split is None else ds.require_split(root, s))
    ]
    out: list[str] = []
    for path in files:
        ds.check_shard(path)
        out.extend(str(v) for v in pq.read_table(path, columns=["sample_id"]).column(0).to_pylist())
    return out


def _flag_text(row: dict[str, Any], th: ChallengeThresholds) -> str:
    parts = []
    for c in CRITERIA:
        v = row.get(c.metric)
        if v is None or not math.isfinite(v):
            parts.append(f"{c.metric}=n/a")
            continue
        mark = "FLAG" if c.fires(v, th.threshold(c.metric)) else "ok"
        parts.append(f"{c.metric}={v:.2f} ({c.op}{th.threshold(c.metric):g}: {mark})")
    return "  ".join(parts[:2]) + "\n" + "  ".join(parts[2:])


def render_sample(split: str, row: dict[str, Any], th: ChallengeThresholds) -> bytes:
    """PNG bytes of one sample: LiDAR frames, GT and expert paths, goals, flags in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PathCollection

    xyz = np.asarray(row["lidar_xyz"], dtype=np.float32).reshape(-1, 3)
    frame = np.asarray(row["lidar_frame"], dtype=np.int64)
    gt = np.vstack([np.zeros((1, 2)), np.asarray(row["traj_gt"], dtype=np.float64).reshape(-1, 2)])
    expert = (
        np.vstack(
            [np.zeros((1, 2)), np.asarray(row["traj_expert"], dtype=np.float64).reshape(-1, 2)]
        )
        if row.get("traj_expert") is not None
        else None
    )
    goal_local = np.asarray(row["goal_local"], dtype=np.float64)
    goal_far = np.asarray(row["goal_far"], dtype=np.float64)

    fig, ax = plt.subplots(figsize=FIGSIZE_IN, dpi=DPI)
    try:
        for k, (colour, name) in enumerate(zip(FRAME_COLOURS, FRAME_NAMES, strict=True)):
            sel = frame == k
            ax.scatter(
                xyz[sel, 0],
                xyz[sel, 1],
                s=POINT_SIZE,
                c=colour,
                label=f"{name} ({int(sel.sum())})",
                linewidths=0,
            )
        ax.plot(gt[:, 0], gt[:, 1], "-o", color="black", ms=3, lw=1.5, label="GT (A*)")
        if expert is not None:
            ax.plot(expert[:, 0], expert[:, 1], "-s", color="#d62728", ms=3, lw=1.2, label="expert")
        ax.plot(*goal_local, marker="*", ms=14, color="#9467bd", ls="none", label="local goal")
        ax.plot(*goal_far, marker="X", ms=11, color="#8c564b", ls="none", label="far goal")
        ax.plot(0, 0, marker=(3, 0, -90), ms=12, color="black", ls="none")
        shown = np.vstack([gt, goal_local[None], goal_far[None], xyz[:, :2] if len(xyz) else gt])
        lo = shown.min(axis=0) - VIEW_MARGIN_M
        hi = shown.max(axis=0) + VIEW_MARGIN_M
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
        challenge = "CHALLENGE" if row.get("challenge") else "not challenge"
        ax.set_title(f"{row['sample_id']} [{split}] {challenge}\n{_flag_text(row, th)}", fontsize=8)
        legend = ax.legend(loc="upper left", fontsize=7)
        # the cloud's dots are tiny on purpose; make their legend swatches readable
        for handle in legend.legend_handles[: len(FRAME_COLOURS)]:
            if isinstance(handle, PathCollection):
                handle.set_sizes([LEGEND_POINT_SIZE])
        ax.grid(alpha=0.3)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    return buf.getvalue()
