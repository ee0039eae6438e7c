"""The ``map`` stage: registered scans -> occupancy grid, cost grid and exports."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.atomic import atomic_dir, params_hash, sha256_file, write_json
from pipeline.cliutil import progress
from pipeline.config import as_dict
from pipeline.errors import InputNotFoundError, MissingDataError
from pipeline.geometry.deskew import Deskewer
from pipeline.geometry.poses import POSES_FILE, read_poses
from pipeline.geometry.register import REPORT as REGISTER_REPORT
from pipeline.geometry.register import check_usable
from pipeline.geometry.transforms import se3_compose, transform_points
from pipeline.grids.evaluate import find_truth_grid, load_truth_grid, precision_recall
from pipeline.grids.export import write_map_server, write_preview
from pipeline.grids.occupancy import EvidenceConfig, OccupancyEvidence, grid_extent, inflate
from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from pipeline.io.extracted import MANIFEST

if TYPE_CHECKING:
    from pipeline.io.extracted import ExtractFolder

REPORT = "report.json"
SUMMARY = "summary.json"
STAGE_VERSION = "1"


@dataclass(frozen=True)
class MapConfig:
    """params.yaml ``map:`` (every knob of the stage, with its default).

    The default ``inflation_m`` = 0.4 is DESIGN §6's minimum: the metric's
    collision radius (0.3) + half a cell (0.05, a point may sit anywhere in its
    cell) + range noise (~0.03 for a VLP-16), rounded up. It is larger than
    ``robot_radius_m`` (0.35, a Husky half-width), which is the floor.

    Attributes:
        resolution_m: cell size.
        robot_radius_m: the robot's half-width; inflation never goes below it.
        inflation_m: lethal radius around occupied cells.
        clearance_weight: clearance cost just outside the lethal radius.
        clearance_decay_m: decay length of the clearance cost.
        unknown_is_lethal: unknown cells are lethal for planning.
        obstacle_z_min_m: obstacle band, lower edge above the local ground.
        obstacle_z_max_m: obstacle band, upper edge above the local ground.
        ground_tolerance_m: points this close to the ground surface are ground.
        ground_cell_m: cell of the coarse ground estimate.
        ground_window_m: grey-opening window of the ground estimate (wider than
            any obstacle footprint whose top could pass for ground).
        max_range_m: ignore returns farther than this (horizontal).
        min_range_m: ignore returns closer than this (the robot's own body).
        azimuth_bins: angular bins of the 2-D beam traversal.
        free_margin_m: beams are free only this far short of the first obstacle.
        beam_pass_height_m: a beam clears a cell only where it runs at most this high
            above the ground there (null: at any height, the 2-D traversal).
        min_hits: scans that must see an obstacle in a cell.
        occupied_ratio: hits / (hits + passes) needed to mark a cell occupied.
        align_range_m: each scan's near ground returns (within this range) fit a
            plane that removes the scan's height/tilt offset from the ground surface.
        align_tolerance_m: residuals within this of their median count as ground
            for that fit.
        align_min_points: fewer near ground returns: no alignment.
        pad_m: grid margin beyond the farthest reachable return.
        free_check_radius_m: a pose needs a non-lethal cell within this radius.
        scan_stride: use every n-th scan (1 = all).
    """

    resolution_m: float = 0.1
    robot_radius_m: float = 0.35
    inflation_m: float = 0.4
    clearance_weight: float = 1.0
    clearance_decay_m: float = 0.5
    unknown_is_lethal: bool = True
    obstacle_z_min_m: float = 0.15
    obstacle_z_max_m: float = 1.5
    ground_tolerance_m: float = 0.1
    ground_cell_m: float = 1.0
    ground_window_m: float = 5.0
    max_range_m: float = 20.0
    min_range_m: float = 1.0
    azimuth_bins: int = 1440
    free_margin_m: float = 0.15
    beam_pass_height_m: float | None = 0.3
    min_hits: int = 2
    occupied_ratio: float = 0.25
    align_range_m: float = 12.0
    align_tolerance_m: float = 0.3
    align_min_points: int = 200
    pad_m: float = 1.0
    free_check_radius_m: float = 1.0
    scan_stride: int = 1

    def evidence_config(self) -> EvidenceConfig:
        return EvidenceConfig(
            resolution_m=self.resolution_m,
            obstacle_z_min_m=self.obstacle_z_min_m,
            obstacle_z_max_m=self.obstacle_z_max_m,
            ground_tolerance_m=self.ground_tolerance_m,
            ground_cell_m=self.ground_cell_m,
            ground_window_m=self.ground_window_m,
            max_range_m=self.max_range_m,
            min_range_m=self.min_range_m,
            azimuth_bins=self.azimuth_bins,
            free_margin_m=self.free_margin_m,
            beam_pass_height_m=self.beam_pass_height_m,
            min_hits=self.min_hits,
            occupied_ratio=self.occupied_ratio,
            align_range_m=self.align_range_m,
            align_tolerance_m=self.align_tolerance_m,
            align_min_points=self.align_min_points,
        )

    @property
    def effective_inflation_m(self) -> float:
        return max(self.inflation_m, self.robot_radius_m)


def _register_outputs(folder: ExtractFolder, register_root: Path) -> tuple[Path, dict[str, Any]]:
    reg_dir = Path(register_root) / folder.bag_id
    root = Path(register_root)
    if not root.is_dir():
        raise InputNotFoundError(
            f"{root}: no such folder; pass the output root of 'drift-data register' (its --out)"
        )
    if (reg_dir / MANIFEST).is_file() or (root / MANIFEST).is_file():
        raise InputNotFoundError(
            f"{root}: holds extract folders, not registrations; pass the output root of "
            "'drift-data register' (its --out, e.g. register) as the first argument"
        )
    if not (reg_dir / POSES_FILE).is_file() or not (reg_dir / REGISTER_REPORT).is_file():
        raise InputNotFoundError(
            f"{reg_dir}: no registered poses for extract folder {folder.path}; "
            f"run 'drift-data register {folder.path.parent} --out {register_root}' first"
        )
    report: dict[str, Any] = json.loads((reg_dir / REGISTER_REPORT).read_text())
    return reg_dir, report


def check_inputs(folder: ExtractFolder, register_root: Path) -> None:
    """Refuse unusable folders before anything is written."""
    check_usable(folder.with_lidar_odometry(Path(register_root) / folder.bag_id))
    _register_outputs(folder, register_root)


def build_map(
    folder: ExtractFolder,
    register_root: Path,
    out_root: Path,
    cfg: MapConfig,
    truth_dir: Path | None = None,
    force: bool = False,
) -> tuple[dict[str, Any], bool]:
    """Build ``out_root/<bag_id>/`` from the extract folder and its registered poses.

    Returns:
        The bag's report and whether it was (re)computed.

    Raises:
        MissingDataError: no motion, no points, no usable poses, or no free space
            around the robot.
        InputNotFoundError: the bag was not registered.
    """
    # a bag registered with --odometry lidar reads that odometry (for the de-skew)
    folder = folder.with_lidar_odometry(Path(register_root) / folder.bag_id)
    check_usable(folder)
    reg_dir, reg_report = _register_outputs(folder, register_root)
    truth_path = find_truth_grid(truth_dir, str(folder.manifest.get("source", "")))
    fingerprint = {
        "manifest_sha256": sha256_file(folder.path / MANIFEST),
        "poses_sha256": sha256_file(reg_dir / POSES_FILE),
        "params_hash": params_hash({"map": as_dict(cfg), "stage": STAGE_VERSION}),
    }
    if truth_path is not None:
        fingerprint["truth_sha256"] = sha256_file(truth_path)
    out_dir = Path(out_root) / folder.bag_id
    if not force and (old := _previous(out_dir)) is not None and old.get("inputs") == fingerprint:
        return old, False

    started = time.perf_counter()
    track = read_poses(reg_dir)
    usable = track.usable.copy()
    usable[np.arange(len(track)) % max(cfg.scan_stride, 1) != 0] = False
    if not usable.any():
        raise MissingDataError(
            f"{reg_dir / POSES_FILE}: no scan has a usable pose (all gaps or empty); "
            "check the odometry of this log"
        )
    extrinsics = {k: np.asarray(v) for k, v in reg_report.get("extrinsics", {}).items()}
    reg_params = reg_report.get("params") or {}
    lidar_override = reg_params.get("lidar_frame")
    # scans get the same motion compensation as in registration (point by point)
    deskewer = Deskewer.from_odom(folder.odom()) if reg_params.get("deskew") else None
    base_poses = track.matrices()
    origin, shape = grid_extent(
        track.position[usable, :2], cfg.max_range_m + cfg.pad_m, cfg.resolution_m
    )
    ev = OccupancyEvidence(cfg.evidence_config(), origin, shape)

    def scans_in_odom(label: str) -> Any:
        with progress() as bar:
            task = bar.add_task(f"map {label} {folder.bag_id}", total=len(track))
            for scan in folder.iter_scans(with_time=deskewer is not None):
                bar.advance(task)
                i = scan.index
                if i >= len(track) or not usable[i] or scan.xyz.shape[0] == 0:
                    continue
                frame = (lidar_override or scan.frame_id).lstrip("/")
                if frame not in extrinsics:
                    raise MissingDataError(
                        f"{reg_dir / REGISTER_REPORT}: no LiDAR extrinsic for frame '{frame}'; "
                        "re-run 'drift-data register --force'"
                    )
                t = se3_compose(base_poses[i], extrinsics[frame])
                if deskewer is None:
                    yield t[:3, 3], transform_points(t, scan.xyz)
                else:
                    pts = deskewer.apply(
                        scan.xyz, scan.t_offset, scan.stamp_ns, extrinsics[frame], target=t
                    )
                    yield t[:3, 3], pts

    for sensor, pts in scans_in_odom("ground"):
        ev.add_ground_candidates(sensor, pts)
    ev.finish_ground()
    # both passes see the same scans: report the first pass's de-skew outcomes
    deskew_counts = deskewer.counts.as_dict() if deskewer is not None else None
    for sensor, pts in scans_in_odom("evidence"):
        ev.add_scan(sensor, pts)
    grid, origin = crop_to_known(ev.classify(), origin, cfg.resolution_m, cfg.pad_m)
    shape = (int(grid.shape[0]), int(grid.shape[1]))
    inflation = cfg.effective_inflation_m
    lethal, cost = inflate(
        grid,
        cfg.resolution_m,
        inflation,
        cfg.clearance_weight,
        cfg.clearance_decay_m,
        cfg.unknown_is_lethal,
    )
    omap = OccupancyMap(
        grid=grid,
        lethal=lethal,
        cost=cost,
        origin=origin,
        resolution=cfg.resolution_m,
        inflation_m=inflation,
    )
    free_frac = _free_around_poses(omap, track.position[usable, :2], cfg.free_check_radius_m)
    if free_frac == 0.0:
        raise MissingDataError(
            f"{folder.path}: the map has no free (non-lethal) cell within "
            f"{cfg.free_check_radius_m} m of any robot pose, so nothing can be planned; "
            "check map.obstacle_z_min_m / map.inflation_m and the registration"
        )
    counts = {
        "free": int((grid == FREE).sum()),
        "occupied": int((grid == OCCUPIED).sum()),
        "unknown": int((grid == UNKNOWN).sum()),
        "lethal": int(lethal.sum()),
    }
    report: dict[str, Any] = {
        "bag_id": folder.bag_id,
        "source": folder.manifest.get("source"),
        "inputs": fingerprint,
        "params": as_dict(cfg),
        "inflation_m": inflation,
        "shape": list(shape),
        "origin": origin.tolist(),
        "resolution_m": cfg.resolution_m,
        "scans_used": int(usable.sum()),
        # scans moved point by point; raw_no_time / raw_no_pose fell back to raw points
        "deskew": deskew_counts,
        "cells": counts,
        "poses_with_free_space": free_frac,
        "seconds": round(time.perf_counter() - started, 3),
    }
    if truth_path is not None:
        t_occ, t_origin, t_res = load_truth_grid(truth_path)
        report["ground_truth"] = str(truth_path)
        report["vs_truth"] = precision_recall(omap, t_occ, t_origin, t_res)
    with atomic_dir(out_dir) as tmp:
        omap.save(tmp / "occupancy.npz")
        write_map_server(omap, tmp / "occupancy.pgm", tmp / "occupancy.yaml")
        write_preview(
            omap,
            tmp / "occupancy.png",
            track.position[track.usable, :2],
            f"{folder.bag_id}: occupancy (inflated {inflation} m)",
        )
        # the timing stays out of report.json (a data file, read by label): summary only
        write_json(tmp / REPORT, {k: v for k, v in report.items() if k != "seconds"})
    return report, True


def crop_to_known(
    grid: np.ndarray, origin: np.ndarray, resolution_m: float, pad_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Crop ``grid`` to its known cells plus ``pad_m`` of unknown margin (origin moves along)."""
    known = np.argwhere(grid != UNKNOWN)
    if known.shape[0] == 0:
        return grid, origin
    pad = int(np.ceil(pad_m / resolution_m))
    lo = np.maximum(known.min(axis=0) - pad, 0)
    hi = np.minimum(known.max(axis=0) + pad + 1, grid.shape)
    cropped = grid[lo[0] : hi[0], lo[1] : hi[1]]
    return cropped, origin + lo[::-1] * resolution_m


def _free_around_poses(m: OccupancyMap, xy: np.ndarray, radius_m: float) -> float:
    """Fraction of poses with a non-lethal cell within ``radius_m``."""
    from scipy import ndimage

    # distance (in cells) from every cell to the nearest non-lethal one
    to_free = (
        np.asarray(ndimage.distance_transform_edt(m.lethal))
        if m.lethal.any()
        else np.zeros(m.shape)
    )
    near_free = to_free * m.resolution <= radius_m
    ij = m.world_to_cell(xy)
    inside = m.inside(ij)
    ok = np.zeros(xy.shape[0], dtype=bool)
    ok[inside] = near_free[ij[inside, 0], ij[inside, 1]]
    return float(ok.mean()) if ok.size else 0.0


def _previous(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / REPORT
    if not (path.is_file() and (out_dir / "occupancy.npz").is_file()):
        return None
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return data


def write_summary(out_root: Path, reports: list[dict[str, Any]], path: Path | None = None) -> None:
    """``map/summary.json``: per-bag cell counts and truth figures (DVC metrics)."""
    bags = {
        r["bag_id"]: {
            k: r[k] for k in ("cells", "poses_with_free_space", "vs_truth", "seconds") if k in r
        }
        for r in reports
    }
    write_json(path or Path(out_root) / SUMMARY, {"bags": bags, "n_bags": len(bags)})
