"""The simulator's public API: ``simulate(SimConfig(...), out_dir) -> [bag paths]``.

Outputs in ``out_dir`` for world ``i`` (stem ``world_{i:03d}``):

- ``<stem>.bag``, ``<stem>_ros2_sqlite3/``, ``<stem>_ros2_mcap/``, ``<stem>.mcap``: the same
  drive in each requested format (topics ``/velodyne_points``, ``/odometry/filtered``,
  ``/tf``, ``/tf_static``, ``/cmd_vel``);
- ``truth/<stem>.truth.parquet``: the true base_link pose in the odom frame at ``odom_hz``
  (table ``truth``; the odom frame is the true start pose);
- ``truth/<stem>.occupancy.npz``: ``grid`` (uint8, 100 where an obstacle occupies the
  robot's height band, else 0), ``origin`` (float64 (2,)) and ``resolution``, in the
  odom frame with the ``[iy, ix]`` convention of :mod:`pipeline.grids.occupancy_map`;
- stamps: a sweep's header stamp is its start and its ``time`` field counts from there;
  it is logged when complete (stamp + 1/rate_hz). Odometry, /tf and /cmd_vel are logged
  at their stamps; /tf_static once at the start (latched / transient-local).
- ``sim_manifest.json``: the config and its hash (a re-run with the same config skips),
  per-world message counts and route events. Nothing in ``out_dir`` holds a timing, so
  the same config writes the same bytes; timings go to ``simulate(report=...)``.

Nothing else in the pipeline imports this module: its only product is bag files.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from pipeline import __version__
from pipeline.atomic import (
    params_hash,
    staging_dir,
    sweep_stale,
    write_json,
    write_npz,
    write_table,
)
from pipeline.errors import UsageError
from pipeline.sim.bagwriter import TOPICS, MultiBagWriter, bag_paths
from pipeline.sim.config import FORMATS, SimConfig, world_stem
from pipeline.sim.lidar import Lidar
from pipeline.sim.messages import MessageFactory, quat_from_euler
from pipeline.sim.robot import Drive, drive
from pipeline.sim.route import Clearance, plan_route
from pipeline.sim.world import World, generate_world
from schemas.tables import TRUTH, schema_metadata

#: what one world's simulation declares to Ray (peak RSS of a 480 s default world)
SIM_MEMORY_GB = 1.5

if TYPE_CHECKING:
    from collections.abc import Callable

    from pipeline.executor import ExecutorConfig

__all__ = ["FORMATS", "SimConfig", "simulate", "simulate_world", "world_stem"]

MANIFEST = "sim_manifest.json"
LIDAR_FRAME = "velodyne"
ROUTE_SLACK_M = 30.0  # plan this much more route than the drive can cover
OCCUPIED = 100


def _truth_table(d: Drive, start_ns: int) -> pa.Table:
    x, y, z, yaw = d.truth_in_odom()
    q = quat_from_euler(d.roll, d.pitch, yaw)
    stamps = start_ns + np.round(d.t * 1e9).astype(np.int64)
    cols = {"stamp_ns": stamps, "x": x, "y": y, "z": z}
    cols.update({k: q[:, i] for i, k in enumerate(("qx", "qy", "qz", "qw"))})
    return pa.table(cols, schema=TRUTH.schema.with_metadata(schema_metadata("truth")))


def occupancy_in_odom(world: World, cfg: SimConfig, d: Drive) -> tuple[np.ndarray, np.ndarray]:
    """The true band occupancy as a grid in the odom frame: (grid, origin).

    The start yaw is a quarter turn, so this is an exact rotation of the world grid.
    """
    x0, y0, _, yaw0 = d.start
    turns = round(yaw0 / (np.pi / 2)) % 4
    blocked = world.blocked(cfg.band_low_m, cfg.band_high_m)
    grid = np.where(blocked, OCCUPIED, 0).astype(np.uint8)
    # odom = R(-yaw0) (world - start): with [iy, ix] arrays that is np.rot90 by +turns
    rot = np.rot90(grid, k=turns)
    h, w = world.shape
    corners = world.origin + np.array([[0, 0], [w, 0], [0, h], [w, h]]) * world.resolution
    c, s = np.cos(yaw0), np.sin(yaw0)
    rel = corners - [x0, y0]
    odom = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    origin = odom.min(axis=0).astype(np.float64)
    return np.ascontiguousarray(rot), origin


def _write_occupancy(path: Path, grid: np.ndarray, origin: np.ndarray, res: float) -> None:
    write_npz(path, grid=grid, origin=origin, resolution=np.float64(res))


def _sweep_poses(d: Drive, t0: float, n_cols: int, period: float) -> np.ndarray:
    tc = t0 + np.arange(n_cols) / n_cols * period
    yaw = np.unwrap(d.yaw)
    cols = [np.interp(tc, d.t, a) for a in (d.x, d.y, d.z, yaw, d.pitch, d.roll)]
    return np.stack(cols, axis=1)


def simulate_world(
    cfg: SimConfig,
    index: int,
    out_dir: Path,
    on_progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Simulate world ``index`` and write its bags and side files; returns its manifest entry."""
    t_start = time.perf_counter()
    stem = world_stem(index)
    world = generate_world(cfg, index)
    clearance = Clearance(world, cfg)
    route = plan_route(
        world,
        cfg,
        cfg.duration_s * cfg.max_speed_mps + ROUTE_SLACK_M,
        np.random.default_rng([cfg.seed, index, 1]),
        clearance=clearance,
    )
    d = drive(world, route, clearance, cfg, np.random.default_rng([cfg.seed, index, 2]))
    lidar = Lidar(world, cfg)
    noise = np.random.default_rng([cfg.seed, index, 3])
    start_ns = cfg.start_stamp_ns + round(index * cfg.world_stride_s * 1e9)

    truth_dir = out_dir / "truth"
    write_table(truth_dir / f"{stem}.truth.parquet", _truth_table(d, start_ns))
    grid, origin = occupancy_in_odom(world, cfg, d)
    _write_occupancy(truth_dir / f"{stem}.occupancy.npz", grid, origin, world.resolution)

    period = 1.0 / cfg.rate_hz
    n_scans = int(np.floor((cfg.duration_s - period) * cfg.rate_hz + 1e-9)) + 1
    odom_stamps = start_ns + np.round(d.t * 1e9).astype(np.int64)
    cmd_every = max(round(cfg.odom_hz / cfg.cmd_vel_hz), 1)
    cmd_idx = np.arange(0, len(d.t), cmd_every)
    # the small messages, in log-time order; scans are interleaved as they are cast
    small = sorted(
        [(int(odom_stamps[k]), 0, int(k)) for k in range(len(d.t))]
        + [(int(odom_stamps[k]), 1, int(k)) for k in cmd_idx]
    )
    static_q = np.array([0.0, 0.0, 0.0, 1.0])
    final = bag_paths(out_dir, stem)
    # the staging folder carries this process's pid, so that a re-run after a kill -9
    # finds the dead writer's folder and sweeps it
    sweep_stale(out_dir)
    staging = staging_dir(out_dir, stem)
    t_cast = 0.0
    with MultiBagWriter(staging, final, cfg.formats, cfg.mcap_compression) as bags:
        msg = MessageFactory(bags.store2)
        bags.write(
            "/tf_static",
            start_ns,
            msg.tf(
                [
                    msg.transform(
                        start_ns,
                        "base_link",
                        LIDAR_FRAME,
                        (cfg.lidar_x_m, 0.0, cfg.lidar_height_m),
                        static_q,
                    )
                ]
            ),
        )
        j = 0
        for i in range(n_scans):
            scan_t = i * period
            stamp = start_ns + round(scan_t * 1e9)
            # a sweep is published once it is complete
            log_time = start_ns + round((scan_t + period) * 1e9)
            while j < len(small) and small[j][0] < log_time:
                _write_small(bags, msg, d, small[j])
                j += 1
            tc = time.perf_counter()
            scan = lidar.sweep(_sweep_poses(d, scan_t, lidar.n_cols, period), noise)
            t_cast += time.perf_counter() - tc
            bags.write(
                "/velodyne_points", log_time, msg.pointcloud(stamp, LIDAR_FRAME, scan.points)
            )
            if on_progress is not None:
                on_progress((i + 1) / n_scans)
        while j < len(small):
            _write_small(bags, msg, d, small[j])
            j += 1
        written = bags.commit()
        counts = dict(bags.counts)
    wall = time.perf_counter() - t_start
    tx, ty, _, _ = d.truth_in_odom()
    drift = np.hypot(tx - d.odom_x, ty - d.odom_y)
    return {
        "stem": stem,
        "files": {
            f: str(p.relative_to(out_dir)) for f, p in zip(cfg.formats, written, strict=True)
        },
        "truth": f"truth/{stem}.truth.parquet",
        "occupancy": f"truth/{stem}.occupancy.npz",
        "start_stamp_ns": start_ns,
        "message_counts": counts,
        "tiles": world.tiles,
        "route_events": [{"kind": k, "at_m": round(a, 2)} for k, a in route.events],
        "driven_m": float(np.sum(np.hypot(np.diff(d.x), np.diff(d.y)))),
        "odom_drift_end_m": float(drift[-1]),
        "odom_drift_max_m": float(drift.max()),
        "seconds": {"total": round(wall, 3), "raycast": round(t_cast, 3)},
        "seconds_per_sim_second": round(wall / cfg.duration_s, 4),
    }


def _write_small(
    bags: MultiBagWriter, msg: MessageFactory, d: Drive, item: tuple[int, int, int]
) -> None:
    stamp, kind, k = item
    if kind == 0:
        bags.write(
            "/odometry/filtered",
            stamp,
            msg.odometry(
                stamp,
                float(d.odom_x[k]),
                float(d.odom_y[k]),
                float(d.odom_yaw[k]),
                float(d.odom_v[k]),
                float(d.odom_w[k]),
            ),
        )
        q = quat_from_euler(np.float64(0.0), np.float64(0.0), np.float64(d.odom_yaw[k]))
        bags.write(
            "/tf",
            stamp,
            msg.tf(
                [
                    msg.transform(
                        stamp, "odom", "base_link", (float(d.odom_x[k]), float(d.odom_y[k]), 0.0), q
                    )
                ]
            ),
        )
    else:
        bags.write("/cmd_vel", stamp, msg.twist(float(d.v_cmd[k]), float(d.w_cmd[k])))


def _expected(cfg: SimConfig, out_dir: Path) -> list[Path]:
    paths: list[Path] = []
    for i in range(cfg.worlds):
        stem = world_stem(i)
        bp = bag_paths(out_dir, stem)
        paths += [bp[f] for f in cfg.formats]
    return paths


def _up_to_date(cfg: SimConfig, out_dir: Path, digest: str) -> bool:
    manifest = out_dir / MANIFEST
    if not manifest.is_file():
        return False
    try:
        old = json.loads(manifest.read_text())
    except (OSError, ValueError):
        return False
    if old.get("config_hash") != digest:
        return False
    side = [p for i in range(cfg.worlds) for p in _truth_paths(out_dir, world_stem(i))]
    return all(p.exists() for p in [*_expected(cfg, out_dir), *side])


def _replace_other_run(cfg: SimConfig, out_dir: Path, force: bool) -> None:
    """A folder that holds another simulation's finished bags is replaced only with
    ``force``, and then whole: its files that this run will not write are removed too, so
    that the folder never mixes two runs. (A run that was cut short left no manifest, and
    is resumed.)"""
    manifest = out_dir / MANIFEST
    try:
        old = json.loads(manifest.read_text()).get("config", {})
    except (OSError, ValueError):
        return
    new = json.loads(json.dumps(cfg.hash_dict()))  # as the manifest stores it
    changed = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    if not changed:
        return  # the same config: outputs missing, or another version of the tool
    if not force:
        shown = ", ".join(f"{k} {old.get(k)} -> {new.get(k)}" for k in changed[:3])
        more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
        raise UsageError(
            f"{out_dir}: holds the bags of another simulation ({shown}{more}); pass "
            "--force to replace them, or --out a new folder"
        )
    keep = set(_expected(cfg, out_dir))
    keep |= {p for i in range(cfg.worlds) for p in _truth_paths(out_dir, world_stem(i))}
    for i in range(int(old.get("worlds", 0))):
        stem = world_stem(i)
        for path in [*bag_paths(out_dir, stem).values(), *_truth_paths(out_dir, stem)]:
            if path not in keep and path.exists():
                shutil.rmtree(path) if path.is_dir() else path.unlink()
    manifest.unlink(missing_ok=True)


def _truth_paths(out_dir: Path, stem: str) -> list[Path]:
    return [out_dir / "truth" / f"{stem}.{s}" for s in ("truth.parquet", "occupancy.npz")]


def simulate(
    cfg: SimConfig,
    out_dir: Path,
    *,
    force: bool = False,
    on_progress: Callable[[int, float], None] | None = None,
    executor: ExecutorConfig | None = None,
    report: Path | None = None,
) -> list[Path]:
    """Simulate ``cfg.worlds`` drives into ``out_dir``; returns the bag paths, world by world.

    ``report``: a JSON file for the run's timings (per world and in all, seconds per
    simulated second), kept out of ``out_dir``; with ``up_to_date`` and no timings when
    the outputs were already up to date.

    A second call with the same config finds ``sim_manifest.json`` and does nothing
    (unless ``force``). ``on_progress(world_index, fraction)`` is called per scan (with the
    ``local`` executor; with ``ray`` one task per world runs and progress is per world).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = params_hash({"config": cfg.hash_dict(), "version": __version__})
    if not force and _up_to_date(cfg, out_dir, digest):
        if report is not None:
            write_json(Path(report), {"config_hash": digest, "up_to_date": True})
        return _expected(cfg, out_dir)
    _replace_other_run(cfg, out_dir, force)
    # a stale manifest must not vouch for half-written outputs
    (out_dir / MANIFEST).unlink(missing_ok=True)
    if executor is None or executor.backend == "local":
        worlds = []
        for i in range(cfg.worlds):
            cb = None if on_progress is None else (lambda f, i=i: on_progress(i, f))
            worlds.append(simulate_world(cfg, i, out_dir, cb))
    else:
        from pipeline.executor import Task, run_tasks

        tasks = [
            Task(world_stem(i), simulate_world, (cfg, i, out_dir), memory_gb=SIM_MEMORY_GB)
            for i in range(cfg.worlds)
        ]
        worlds = run_tasks(tasks, executor, description="simulate")
    timing_keys = ("seconds", "seconds_per_sim_second")
    timings = {w["stem"]: {k: w.pop(k) for k in timing_keys} for w in worlds}
    total = sum(t["seconds"]["total"] for t in timings.values())
    write_json(
        out_dir / MANIFEST,
        {
            "tool": f"drift-data simulate {__version__}",
            "config_hash": digest,
            "config": cfg.hash_dict(),
            "topics": TOPICS,
            "lidar_frame": LIDAR_FRAME,
            "point_step": 32 if cfg.padded_points else 22,
            "worlds": worlds,
        },
    )
    if report is not None:
        write_json(
            Path(report),
            {
                "tool": f"drift-data simulate {__version__}",
                "config_hash": digest,
                "worlds": timings,
                "seconds_total": round(total, 3),
                "seconds_per_sim_second": round(total / (cfg.duration_s * cfg.worlds), 4),
            },
        )
    return _expected(cfg, out_dir)
