"""Occupancy map quality against a true obstacle layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap

TRUTH_GRID_SUFFIX = ".occupancy.npz"


def find_truth_grid(truth_dir: Path | None, source: str) -> Path | None:
    """``truth_dir/<stem>.occupancy.npz`` for a log whose source path is ``source``."""
    if truth_dir is None or not source:
        return None
    candidate = Path(truth_dir) / f"{Path(source.rstrip('/')).stem}{TRUTH_GRID_SUFFIX}"
    return candidate if candidate.is_file() else None


def load_truth_grid(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """(occupied bool grid, origin (2,), resolution) of a true layout npz."""
    with np.load(path) as z:
        return z["grid"] == OCCUPIED, np.asarray(z["origin"], np.float64), float(z["resolution"])


def precision_recall(
    m: OccupancyMap,
    truth_occ: np.ndarray,
    truth_origin: np.ndarray,
    truth_res: float,
    tol_cells: int = 1,
) -> dict[str, float | int]:
    """Precision/recall of occupied cells on the cells the map knows, with a tolerance.

    The truth is sampled at the map's cell centres. A mapped occupied cell is a
    true positive when a true obstacle lies within ``tol_cells``; a true obstacle
    cell (among known cells) is recalled when a mapped occupied cell lies within
    ``tol_cells``.
    """
    h, w = m.shape
    iy, ix = np.mgrid[0:h, 0:w]
    centres = m.cell_to_world(np.stack([iy, ix], axis=-1))
    tij = np.floor((centres - truth_origin) / truth_res).astype(np.int64)
    tx, ty = tij[..., 0], tij[..., 1]
    inside = (tx >= 0) & (tx < truth_occ.shape[1]) & (ty >= 0) & (ty < truth_occ.shape[0])
    true_occ = np.zeros((h, w), dtype=bool)
    true_occ[inside] = truth_occ[ty[inside], tx[inside]]
    known = (m.grid != UNKNOWN) & inside
    ours = m.grid == OCCUPIED
    k = 2 * tol_cells + 1
    near_true = ndimage.binary_dilation(true_occ, structure=np.ones((k, k), bool))
    near_ours = ndimage.binary_dilation(ours, structure=np.ones((k, k), bool))
    pred = ours & known
    actual = true_occ & known
    tp_p = int((pred & near_true).sum())
    tp_r = int((actual & near_ours).sum())
    on_grid = true_occ & inside
    missed_free = on_grid & (m.grid == FREE) & ~near_ours
    return {
        "precision": tp_p / int(pred.sum()) if pred.any() else float("nan"),
        "recall": tp_r / int(actual.sum()) if actual.any() else float("nan"),
        "mapped_occupied_cells": int(pred.sum()),
        "true_occupied_known_cells": int(actual.sum()),
        "true_occupied_mapped_free": (
            int(missed_free.sum()) / int(on_grid.sum()) if on_grid.any() else float("nan")
        ),
        "tolerance_cells": tol_cells,
    }
