"""The ``register`` stage: one refined base_link pose per scan, and a voxelized map.

Pose per scan = odometry interpolated at the scan stamp (linear + slerp), then,
when enabled, refined by scan-to-local-map ICP seeded with the previous refined
pose composed with the odometry increment.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.atomic import atomic_dir, params_hash, sha256_file, write_json
from pipeline.cliutil import progress
from pipeline.config import as_dict
from pipeline.errors import MissingDataError, UsageError
from pipeline.geometry.deskew import Deskewer
from pipeline.geometry.leveling import leveling_transform
from pipeline.geometry.loop_closure import Keyframes, LoopConfig, apply_corrections, close_loops
from pipeline.geometry.poses import (
    SOURCE_EMPTY,
    SOURCE_GAP,
    SOURCE_ICP,
    SOURCE_ODOM,
    PoseTrack,
    write_poses,
)
from pipeline.geometry.registration import IcpConfig, LocalMapIcp, VoxelMap, write_pcd
from pipeline.geometry.trajectory_error import ate, find_truth, read_truth
from pipeline.geometry.transforms import (
    interpolate_poses,
    se3,
    se3_compose,
    se3_inverse,
    se3_parts,
    static_transform,
    transform_points,
)
from pipeline.io.extracted import LIDAR_ODOM, MANIFEST

if TYPE_CHECKING:
    from pipeline.io.extracted import ExtractFolder

REPORT = "report.json"
MAP_PCD = "map.pcd"
SUMMARY = "summary.json"
# wall/CPU timings: returned and put in summary.json, never written to the data file report.json
TIMING_KEYS = ("seconds", "scans_per_s", "cpu_seconds", "scans_per_cpu_s")
STAGE_VERSION = "1"


#: where each scan's guess comes from: the log's odometry, or KISS-ICP on the scans
ODOMETRY = ("wheel", "lidar")


@dataclass(frozen=True)
class RegisterConfig:
    """params.yaml ``register:`` (every knob of the stage, with its default).

    Attributes:
        icp: refine odometry with scan-to-local-map ICP.
        voxel_m: voxel size of scans and local map for ICP.
        map_voxel_m: voxel size of the accumulated ``map.pcd``.
        max_odom_gap_s: odometry samples further apart than this around a scan
            stamp mark the scan as a gap (default: one 10 Hz scan period).
        base_frame: the robot frame odometry reports (child of odom).
        lidar_frame: overrides the scans' header frame when set.
        max_correspondence_m: ICP inlier distance.
        max_iterations: ICP iterations.
        min_fitness: reject ICP below this inlier fraction.
        max_rmse_m: reject ICP above this inlier RMSE.
        max_correction_m: reject ICP moving the guess further than this.
        max_correction_deg: reject ICP turning the guess more than this.
        local_map_keyframes: keyframes in the rolling local map.
        keyframe_dist_m: travel that makes a new keyframe.
        keyframe_angle_deg: turn that makes a new keyframe.
        normal_radius_m: normal estimation radius on the local map.
        normal_max_nn: normal estimation neighbours.
        max_source_points: ICP uses at most this many (voxelized) scan points.
        ground_share: at most this share of them from below ``ground_below_m``.
        ground_below_m: sensor-frame z under which a point counts as ground-ish.
        fuse_odometry: blend each ICP correction with the odometry increment by
            information (directions the scene does not constrain keep odometry).
        icp_sigma_m: point-to-plane residual noise assumed for that blend.
        prior_sigma_m: per-scan translation uncertainty of the odometry increment.
        prior_sigma_deg: per-scan rotation uncertainty of the odometry increment.
        min_range_m: drop returns closer than this (the robot's own body).
        seed: seed of the source point subsampling.
        deskew: motion-compensate each sweep, every point by the odometry pose
            interpolated at its own time (needs t_offset; see pipeline.geometry.deskew).
        level: rotate the registered trajectory and map so that the plane fitted
            to the driven path is level (the start tilt is unobservable otherwise).
        level_min_extent_m: path spread (std) a direction needs to be leveled.
        loops: loop closure after the sequential pass (:mod:`.loop_closure`; off by
            default).
    """

    icp: bool = True
    voxel_m: float = 0.2
    map_voxel_m: float = 0.1
    max_odom_gap_s: float = 0.1
    base_frame: str = "base_link"
    lidar_frame: str | None = None
    max_correspondence_m: float = 0.4
    max_iterations: int = 20
    min_fitness: float = 0.5
    max_rmse_m: float = 0.25
    max_correction_m: float = 0.5
    max_correction_deg: float = 5.0
    local_map_keyframes: int = 12
    keyframe_dist_m: float = 1.0
    keyframe_angle_deg: float = 10.0
    normal_radius_m: float = 1.0
    normal_max_nn: int = 20
    max_source_points: int = 3000
    ground_share: float = 0.3
    ground_below_m: float = -0.3
    fuse_odometry: bool = True
    icp_sigma_m: float = 0.05
    prior_sigma_m: float = 0.005
    prior_sigma_deg: float = 0.05
    min_range_m: float = 1.0
    seed: int = 0
    deskew: bool = True
    level: bool = True
    level_min_extent_m: float = 5.0
    loops: LoopConfig = field(default_factory=LoopConfig)

    def icp_config(self) -> IcpConfig:
        return IcpConfig(
            voxel_m=self.voxel_m,
            max_correspondence_m=self.max_correspondence_m,
            max_iterations=self.max_iterations,
            min_fitness=self.min_fitness,
            max_rmse_m=self.max_rmse_m,
            max_correction_m=self.max_correction_m,
            max_correction_deg=self.max_correction_deg,
            local_map_keyframes=self.local_map_keyframes,
            keyframe_dist_m=self.keyframe_dist_m,
            keyframe_angle_deg=self.keyframe_angle_deg,
            normal_radius_m=self.normal_radius_m,
            normal_max_nn=self.normal_max_nn,
            max_source_points=self.max_source_points,
            ground_share=self.ground_share,
            ground_below_m=self.ground_below_m,
            fuse_odometry=self.fuse_odometry,
            icp_sigma_m=self.icp_sigma_m,
            prior_sigma_m=self.prior_sigma_m,
            prior_sigma_deg=self.prior_sigma_deg,
            min_range_m=self.min_range_m,
        )


def input_fingerprint(
    folder: ExtractFolder, cfg: RegisterConfig, truth: Path | None
) -> dict[str, str]:
    """What the outputs of one bag depend on (compared on re-runs)."""
    fp = {
        "manifest_sha256": sha256_file(folder.path / MANIFEST),
        "params_hash": params_hash({"register": as_dict(cfg), "stage": STAGE_VERSION}),
    }
    if truth is not None:
        fp["truth_sha256"] = sha256_file(truth)
    return fp


def check_usable(folder: ExtractFolder, odometry: str = "wheel") -> np.ndarray:
    """Refuse folders without motion (unless ``odometry`` is ``lidar``) or points; return
    the per-scan point counts."""
    if odometry not in ODOMETRY:
        raise UsageError(f"--odometry {odometry}: expected one of {', '.join(ODOMETRY)}")
    if odometry == "wheel":
        folder.require_odometry()
    n_points = folder.scan_n_points
    if n_points.shape[0] == 0 or not (n_points > 0).any():
        raise MissingDataError(
            f"{folder.path}: all {n_points.shape[0]} scans are empty (no points); "
            "check the LiDAR topic chosen at extraction ('drift-data extract --lidar-topic TOPIC')"
        )
    return n_points


def register_bag(
    folder: ExtractFolder,
    out_root: Path,
    cfg: RegisterConfig,
    truth_dir: Path | None = None,
    force: bool = False,
    odometry: str = "wheel",
    threads: int = 1,
) -> tuple[dict[str, Any], bool]:
    """Register one extract folder into ``out_root/<bag_id>/``.

    ``odometry`` ``wheel`` (the default) takes each scan's guess from the extract's
    odometry; ``lidar`` from KISS-ICP run over the scans (:mod:`.lidar_odometry`), which
    is then also written as ``lidar_odom.parquet`` for the later stages, and the local
    ICP refinement is skipped (KISS-ICP already registers every scan to its local map).

    Returns:
        The bag's report and whether it was (re)computed (False: skipped, unchanged).

    Raises:
        MissingDataError: no motion source, all scans empty, or no LiDAR extrinsic.
    """
    n_points = check_usable(folder, odometry)
    truth_path = find_truth(truth_dir, str(folder.manifest.get("source", "")))
    fingerprint = input_fingerprint(folder, cfg, truth_path)
    if odometry != "wheel":
        fingerprint["odometry"] = odometry
    out_dir = Path(out_root) / folder.bag_id
    if (
        not force
        and (old := _previous_report(out_dir)) is not None
        and old.get("inputs") == fingerprint
    ):
        return old, False

    started, cpu_started = time.perf_counter(), time.process_time()
    stamps = folder.scan_stamps
    tf_static = folder.tf_static()
    lidar_track = None
    if odometry == "lidar":
        lidar_track = _lidar_odometry(folder, cfg, tf_static)
        odom = lidar_track.table()
    else:
        odom = folder.odom()
    o_pos = np.stack([odom["x"], odom["y"], odom["z"]], axis=1)
    o_q = np.stack([odom["qx"], odom["qy"], odom["qz"], odom["qw"]], axis=1)
    interp = interpolate_poses(odom["stamp_ns"], o_pos, o_q, stamps)
    max_gap_s = cfg.max_odom_gap_s
    if lidar_track is not None and len(stamps) > 1:  # one pose per scan: a scan period apart
        max_gap_s = 2.5 * float(np.median(np.diff(stamps))) * 1e-9
    gap = ~interp.inside | (interp.gap_s > max_gap_s)

    n = stamps.shape[0]
    ref_pos = np.full((n, 3), np.nan)
    ref_q = np.full((n, 4), np.nan)
    fitness = np.full(n, np.nan, dtype=np.float32)
    rmse = np.full(n, np.nan, dtype=np.float32)
    source = np.empty(n, dtype=object)
    extrinsics: dict[str, np.ndarray] = {}
    use_icp = cfg.icp and lidar_track is None
    icp = LocalMapIcp(cfg.icp_config(), seed=cfg.seed, threads=threads) if use_icp else None
    vmap = VoxelMap(cfg.map_voxel_m)
    deskewer = Deskewer.from_odom(odom) if cfg.deskew else None
    prev_odom: np.ndarray | None = None
    prev_ref: np.ndarray | None = None
    n_icp_tried = 0
    # loop closure moves poses after the pass, so map.pcd is then built in a second one
    keyframes = Keyframes(cfg.loops) if (use_icp and cfg.loops.enabled) else None

    with progress() as bar:
        task = bar.add_task(f"register {folder.bag_id}", total=n)
        for scan in folder.iter_scans(with_time=cfg.deskew):
            i = scan.index
            bar.advance(task)
            if not interp.inside[i]:
                source[i] = SOURCE_GAP
                continue
            t_odom = se3(interp.position[i], interp.quat[i])
            guess = (
                t_odom
                if prev_odom is None or prev_ref is None
                else (prev_ref @ se3_inverse(prev_odom) @ t_odom)
            )
            pose = guess
            if gap[i]:
                source[i] = SOURCE_GAP
            elif n_points[i] == 0:
                source[i] = SOURCE_EMPTY
            else:
                frame = (cfg.lidar_frame or scan.frame_id).lstrip("/")
                if frame not in extrinsics:
                    if lidar_track is not None:  # no link: the LiDAR frame is the base
                        t_bl = _extrinsic_or_none(tf_static, cfg.base_frame, frame)
                        extrinsics[frame] = t_bl if t_bl is not None else np.eye(4)
                    else:
                        extrinsics[frame] = static_transform(
                            tf_static, cfg.base_frame, frame, str(folder.path / "tf_static.json")
                        )
                t_base_lidar = extrinsics[frame]
                source[i] = SOURCE_ODOM
                xyz = scan.xyz
                if deskewer is not None:
                    xyz = deskewer.apply(xyz, scan.t_offset, scan.stamp_ns, t_base_lidar)
                if icp is not None:
                    prepared = icp.prepare(xyz)
                    res = icp.register(prepared, se3_compose(guess, t_base_lidar))
                    if np.isfinite(res.fitness):
                        n_icp_tried += 1
                    fitness[i], rmse[i] = res.fitness, res.rmse
                    pose = se3_compose(res.pose, se3_inverse(t_base_lidar))
                    if res.accepted:
                        source[i] = SOURCE_ICP
                        if keyframes is not None:
                            keyframes.offer(i, int(stamps[i]), se3_compose(pose, t_base_lidar), xyz)
                if keyframes is None:
                    vmap.add(transform_points(se3_compose(pose, t_base_lidar), xyz))
            ref_pos[i], ref_q[i] = se3_parts(pose)
            prev_odom, prev_ref = t_odom, pose
    loop_report: dict[str, Any] | None = None
    if keyframes is not None:
        corr, loop_report = close_loops(keyframes, threads=threads)
        finite = np.isfinite(ref_pos).all(axis=1)
        if len(keyframes.stamp_ns) and finite.any():
            kf_t = np.asarray(keyframes.stamp_ns, dtype=np.int64)
            ref_pos[finite], ref_q[finite] = apply_corrections(
                stamps[finite], ref_pos[finite], ref_q[finite], kf_t, corr
            )
        vmap = _map_points(folder, cfg, ref_pos, ref_q, extrinsics, deskewer, source)
    level_t = np.eye(4)
    if (cfg.icp or lidar_track is not None) and cfg.level:
        finite = np.isfinite(ref_pos).all(axis=1)
        level_t = leveling_transform(ref_pos[finite], cfg.level_min_extent_m)
        lev = se3_compose(level_t, se3(ref_pos[finite], ref_q[finite]))
        ref_pos[finite], ref_q[finite] = se3_parts(lev)
    elapsed = time.perf_counter() - started
    cpu = time.process_time() - cpu_started

    track = PoseTrack(
        scan_index=np.arange(n, dtype=np.int32),
        stamp_ns=stamps,
        position=ref_pos,
        quat=ref_q,
        odom_position=interp.position,
        odom_quat=interp.quat,
        icp_fitness=fitness,
        icp_rmse=rmse,
        source=source,
    )
    counts = {
        s: int(np.sum(source == s)) for s in (SOURCE_ICP, SOURCE_ODOM, SOURCE_GAP, SOURCE_EMPTY)
    }
    report: dict[str, Any] = {
        "bag_id": folder.bag_id,
        "source": folder.manifest.get("source"),
        "inputs": fingerprint,
        "params": as_dict(cfg),
        "scans": n,
        "counts": counts,
        "scans_outside_odometry": int(np.sum(~interp.inside)),
        "scans_across_odom_gaps": int(np.sum(interp.inside & gap)),
        # scans moved point by point; raw_no_time / raw_no_pose fell back to raw points
        "scans_deskewed": deskewer.counts.deskewed if deskewer is not None else 0,
        "deskew": deskewer.counts.as_dict() if deskewer is not None else None,
        "leveling_tilt_deg": float(np.degrees(np.arccos(np.clip(level_t[2, 2], -1.0, 1.0)))),
        "icp": {
            "enabled": cfg.icp,
            "tried": n_icp_tried,
            "accepted": counts[SOURCE_ICP],
            "acceptance_rate": counts[SOURCE_ICP] / n_icp_tried if n_icp_tried else None,
            "median_fitness": _nanmedian(fitness),
            "median_rmse_m": _nanmedian(rmse),
            # local-map windows restarted after a run of rejected scans
            "window_restarts": icp.restarts if icp is not None else 0,
        },
        **({"loops": loop_report} if loop_report is not None else {}),
        "map_points": len(vmap),
        # T_base_lidar per LiDAR frame, so later stages move scans exactly as here
        "extrinsics": {k: v.tolist() for k, v in extrinsics.items()},
        "base_frame": cfg.base_frame,
        **({"odometry": lidar_track.record} if lidar_track is not None else {}),
        "seconds": round(elapsed, 3),
        "scans_per_s": round(n / elapsed, 2) if elapsed > 0 else None,
        # CPU time of this process (all threads): the figure that does not depend on load
        "cpu_seconds": round(cpu, 3),
        "scans_per_cpu_s": round(n / cpu, 2) if cpu > 0 else None,
    }
    if truth_path is not None:
        truth = read_truth(truth_path)
        report["ground_truth"] = str(truth_path)
        ok = track.usable
        report["ate"] = ate(
            stamps[ok],
            {"odometry": interp.position[ok], "registered": ref_pos[ok]},
            truth,
        )
    with atomic_dir(out_dir) as tmp:
        write_poses(tmp / "poses.parquet", track)
        if lidar_track is not None:
            from pipeline.io.extract import write_odom_columns

            write_odom_columns(tmp / LIDAR_ODOM, odom, "odom", cfg.base_frame)
        write_pcd(str(tmp / MAP_PCD), transform_points(level_t, vmap.points()))
        write_json(tmp / REPORT, {k: v for k, v in report.items() if k not in TIMING_KEYS})
    return report, True


def _map_points(
    folder: ExtractFolder,
    cfg: RegisterConfig,
    ref_pos: np.ndarray,
    ref_q: np.ndarray,
    extrinsics: dict[str, np.ndarray],
    deskewer: Deskewer | None,
    source: np.ndarray,
) -> VoxelMap:
    """``map.pcd``'s points from the final poses (a second pass over the scans)."""
    vmap = VoxelMap(cfg.map_voxel_m)
    used = (source == SOURCE_ICP) | (source == SOURCE_ODOM)
    for scan in folder.iter_scans(with_time=cfg.deskew):
        i = scan.index
        if not used[i]:
            continue
        t_base_lidar = extrinsics[(cfg.lidar_frame or scan.frame_id).lstrip("/")]
        xyz = scan.xyz
        if deskewer is not None:
            xyz = deskewer.apply(xyz, scan.t_offset, scan.stamp_ns, t_base_lidar)
        pose = se3(ref_pos[i], ref_q[i])
        vmap.add(transform_points(se3_compose(pose, t_base_lidar), xyz))
    return vmap


def _extrinsic_or_none(tf_static: Any, base: str, frame: str) -> np.ndarray | None:
    try:
        return static_transform(tf_static, base, frame, "tf_static")
    except MissingDataError:
        return None


def _lidar_odometry(folder: ExtractFolder, cfg: RegisterConfig, tf_static: Any) -> Any:
    from pipeline.geometry.lidar_odometry import kiss_icp_track

    def extrinsic(frame: str) -> np.ndarray | None:
        return _extrinsic_or_none(tf_static, cfg.base_frame, (cfg.lidar_frame or frame).lstrip("/"))

    with progress() as bar:
        task = bar.add_task(f"lidar odometry {folder.bag_id}", total=len(folder.scan_stamps))
        return kiss_icp_track(
            folder, extrinsic, min_range_m=cfg.min_range_m, on_scan=lambda: bar.advance(task)
        )


def _nanmedian(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def _previous_report(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / REPORT
    if not (path.is_file() and (out_dir / "poses.parquet").is_file()):
        return None
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return data


def summarize(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """``register/summary.json``: the per-bag figures DVC tracks as metrics."""
    bags: dict[str, Any] = {}
    for r in reports:
        entry: dict[str, Any] = {
            "scans": r["scans"],
            "counts": r["counts"],
            "icp_acceptance_rate": r["icp"]["acceptance_rate"],
            # timings only for bags computed in this run (report.json holds none)
            **{k: r[k] for k in TIMING_KEYS if k in r},
        }
        if "ate" in r:
            entry["ate"] = r["ate"]
        if "loops" in r:
            entry["loops"] = r["loops"]
        bags[r["bag_id"]] = entry
    return {"bags": bags, "n_bags": len(bags)}


def write_summary(out_root: Path, reports: list[dict[str, Any]], path: Path | None = None) -> None:
    write_json(path or Path(out_root) / SUMMARY, summarize(reports))
