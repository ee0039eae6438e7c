"""Absolute trajectory error against ground-truth poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pipeline.geometry.transforms import interpolate_poses
from schemas import check_version

TRUTH_SUFFIX = ".truth.parquet"


def find_truth(truth_dir: Path | None, source: str) -> Path | None:
    """``truth_dir/<stem>.truth.parquet`` for a log whose source path is ``source``."""
    if truth_dir is None or not source:
        return None
    candidate = Path(truth_dir) / f"{Path(source.rstrip('/')).stem}{TRUTH_SUFFIX}"
    return candidate if candidate.is_file() else None


def read_truth(path: Path) -> dict[str, np.ndarray]:
    """Ground-truth poses (schema ``truth``) as arrays sorted by stamp."""
    pf = pq.ParquetFile(path)
    check_version("truth", pf.schema_arrow.metadata, str(path))
    t = pf.read()
    order = np.argsort(t.column("stamp_ns").to_numpy(), kind="stable")
    return {
        name: np.asarray(t.column(name).to_numpy(zero_copy_only=False))[order]
        for name in ("stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw")
    }


def umeyama_se2(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (2, 2) and translation (2,) that best map ``est`` xy onto ``ref`` xy."""
    mu_e, mu_r = est.mean(axis=0), ref.mean(axis=0)
    e, r = est - mu_e, ref - mu_r
    cross = float(np.sum(e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]))
    dot = float(np.sum(e[:, 0] * r[:, 0] + e[:, 1] * r[:, 1]))
    th = np.arctan2(cross, dot)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return rot, mu_r - rot @ mu_e


def ate(
    stamps_ns: np.ndarray, positions: dict[str, np.ndarray], truth: dict[str, np.ndarray]
) -> dict[str, dict[str, float]]:
    """ATE RMSE of each named position track against the truth at the same stamps.

    Args:
        stamps_ns: (N,) stamps of the estimates.
        positions: name -> (N, 3) estimated base_link positions (NaN rows ignored).
        truth: the ground truth from :func:`read_truth`.

    Returns:
        name -> {"rmse_m" (3-D, no alignment), "xy_rmse_m" (no alignment),
        "xy_rmse_se2_aligned_m", "max_m", "n"}.
    """
    tp = np.stack([truth["x"], truth["y"], truth["z"]], axis=1)
    tq = np.stack([truth["qx"], truth["qy"], truth["qz"], truth["qw"]], axis=1)
    ref = interpolate_poses(truth["stamp_ns"], tp, tq, stamps_ns)
    out: dict[str, dict[str, float]] = {}
    for name, est in positions.items():
        ok = ref.inside & np.isfinite(est).all(axis=1)
        if not ok.any():
            continue
        e, r = est[ok], ref.position[ok]
        err = np.linalg.norm(e - r, axis=1)
        err_xy = np.linalg.norm(e[:, :2] - r[:, :2], axis=1)
        rot, trans = umeyama_se2(e[:, :2], r[:, :2])
        aligned = e[:, :2] @ rot.T + trans
        err_al = np.linalg.norm(aligned - r[:, :2], axis=1)
        out[name] = {
            "rmse_m": float(np.sqrt(np.mean(err**2))),
            "xy_rmse_m": float(np.sqrt(np.mean(err_xy**2))),
            "xy_rmse_se2_aligned_m": float(np.sqrt(np.mean(err_al**2))),
            "max_m": float(err.max()),
            "n": int(ok.sum()),
        }
    return out
