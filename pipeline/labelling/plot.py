"""``labels.png``: the map, the driven path, test blocks, and a few labels with their goals."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.atomic import atomic_path
from pipeline.grids.occupancy_map import OCCUPIED, UNKNOWN
from pipeline.labelling.planner import to_world

if TYPE_CHECKING:
    from pathlib import Path

    from pipeline.grids.occupancy_map import OccupancyMap
    from pipeline.labelling.anchors import Anchors
    from pipeline.labelling.config import LabelConfig
    from pipeline.labelling.planner import Labels
    from pipeline.labelling.split import BlockSplit

# grey levels of the background: free, inflated (lethal), occupied, unknown
_SHADES = {"free": 1.0, "lethal": 0.8, "occupied": 0.0, "unknown": 0.55}


def plot_labels(
    path: Path,
    occ: OccupancyMap,
    driven_xy: np.ndarray,
    anchors: Anchors,
    labels: Labels,
    split: BlockSplit | None,
    cfg: LabelConfig,
) -> None:
    """Draw the bag's labels overview and write it atomically to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    img = np.full(occ.shape, _SHADES["free"])
    img[occ.lethal] = _SHADES["lethal"]
    img[occ.grid == UNKNOWN] = _SHADES["unknown"]
    img[occ.grid == OCCUPIED] = _SHADES["occupied"]
    h, w = occ.shape
    x0, y0 = occ.origin
    extent = (x0, x0 + w * occ.resolution, y0, y0 + h * occ.resolution)
    fig, ax = plt.subplots(figsize=(9, 9), dpi=110)
    ax.imshow(
        img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=extent, interpolation="nearest"
    )
    if split is not None:
        b = split.block_m
        for i, (bx, by) in enumerate(sorted(split.test_blocks)):
            ax.add_patch(
                Rectangle(
                    (bx * b, by * b), b, b, color="tab:orange", alpha=0.18,
                    label="test blocks" if i == 0 else None,
                )
            )  # fmt: skip
    ax.plot(driven_xy[:, 0], driven_xy[:, 1], color="tab:blue", lw=1.0, label="driven path")
    n = len(labels.anchor)
    if n:
        pick = np.unique(np.linspace(0, n - 1, min(cfg.plot_samples, n)).astype(np.int64))
        for j, i in enumerate(pick):
            a = int(labels.anchor[i])
            pose = anchors.pose[a]
            gt = np.vstack([pose[None, :2], to_world(pose, labels.traj[i])])
            ax.plot(
                gt[:, 0], gt[:, 1], color="tab:green", lw=2.0, label="A* label" if j == 0 else None
            )
            g = labels.goal_xy[i]
            ax.plot([gt[-1, 0], g[0]], [gt[-1, 1], g[1]], color="tab:green", lw=0.6, ls=":")
            ax.plot(*g, marker="*", color="tab:red", ms=11, label="goal" if j == 0 else None)
            ex = anchors.expert[a]
            if np.isfinite(ex).all():
                e = np.vstack([pose[None, :2], ex])
                ax.plot(e[:, 0], e[:, 1], color="tab:purple", lw=1.5, ls="--",
                        label="expert" if j == 0 else None)  # fmt: skip
            ax.plot(*pose[:2], marker="o", color="k", ms=4)
    ax.set_xlabel("x (m, odom)")
    ax.set_ylabel("y (m, odom)")
    ax.set_title(f"{n} labels; black occupied, light grey inflated, mid grey unknown")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_aspect("equal")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
