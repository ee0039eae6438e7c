from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.sim.config import SimConfig
from pipeline.sim.lidar import Lidar, point_dtype
from pipeline.sim.world import Material, World, generate_world

REAL = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real"
REAL_PCD = REAL / "nebula-vlp16" / "1673400472138016708.pcd"
EXACT = SimConfig(range_noise_m=0.0, dropout=0.0, far_dropout=0.0)
WALL_X = 20.0
WALL_TOP = 3.0


def _wall_world() -> World:
    """Flat ground and one 3 m wall whose near face is the plane x = 20 m."""
    n = 400
    res = 0.1
    w = World(
        origin=np.zeros(2),
        resolution=res,
        ground=np.zeros((n, n), dtype=np.float32),
        lo=np.zeros((n, n), dtype=np.float32),
        hi=np.zeros((n, n), dtype=np.float32),
        material=np.zeros((n, n), dtype=np.uint8),
    )
    ix = int(WALL_X / res)
    w.hi[5:-5, ix : ix + 3] = WALL_TOP
    w.material[5:-5, ix : ix + 3] = Material.WALL
    return w


def _static_poses(lidar: Lidar, x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    return np.tile([x, y, z, yaw, 0.0, 0.0], (lidar.n_cols, 1))


def test_hits_a_known_wall_and_the_ground_at_the_right_range() -> None:
    lidar = Lidar(_wall_world(), EXACT)
    origin = np.array([[10.0, 20.0, 0.6]])
    r, mat = lidar.cast(origin, np.array([0.0]), np.tan(lidar.el)[None])
    el = lidar.el
    # rings whose ray is still below the wall's top at 10 m hit its face
    on_wall = 0.6 + 10.0 * np.tan(el) < WALL_TOP
    ground = (el < 0) & (0.6 / np.tan(-np.minimum(el, -1e-9)) < 10.0)
    hits_wall = on_wall & ~ground
    assert hits_wall.sum() >= 5
    np.testing.assert_allclose(r[0, hits_wall], 10.0, atol=lidar.res + 1e-6)
    assert np.all(mat[0, hits_wall] == Material.WALL)
    # the ground, a plane at z=0, is met exactly where geometry says
    np.testing.assert_allclose(r[0, ground], 0.6 / np.tan(-el[ground]), rtol=1e-6)
    assert np.all(mat[0, ground] == Material.GROUND)
    # the top ring clears the wall and sees the sky: no return
    assert not np.isfinite(r[0, -1])


def test_sweep_points_are_in_the_sensor_frame_with_driver_fields() -> None:
    lidar = Lidar(_wall_world(), EXACT)
    scan = lidar.sweep(_static_poses(lidar, 10.0, 20.0, 0.0), np.random.default_rng(0))
    p = scan.points
    assert p.dtype == point_dtype(False) and p.dtype.itemsize == 22
    assert point_dtype(True).itemsize == 32
    # column 0 fires along +x: its wall returns lie at x = 20 - 10 - lidar_x
    first = p[: np.argmax(np.diff(p["time"]) > 0) + 1]
    wall = first[first["z"] > -0.5]
    np.testing.assert_allclose(wall["x"], WALL_X - 10.0 - EXACT.lidar_x_m, atol=0.11)
    assert np.all(np.diff(p["time"]) >= 0) and p["time"].max() < 1.0 / EXACT.rate_hz
    assert set(np.unique(p["ring"])) <= set(range(16))


def test_raycast_is_one_vectorized_call_per_sweep(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = SimConfig()
    lidar = Lidar(generate_world(cfg, 0), cfg)
    shapes: list[tuple[int, ...]] = []
    real_cast = lidar.cast

    def spy(
        origin: np.ndarray, heading: np.ndarray, tan_el: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        shapes.append(tan_el.shape)
        return real_cast(origin, heading, tan_el)

    monkeypatch.setattr(lidar, "cast", spy)
    z = float(lidar.world.ground_at(np.array([5.0, 10.0])))
    t0 = time.perf_counter()
    lidar.sweeps([_static_poses(lidar, 5.0, 10.0, z)] * 2, np.random.default_rng(0))
    elapsed = time.perf_counter() - t0
    assert shapes == [(2 * 1800, 16)]  # every ray of both sweeps in one call
    # 57,600 rays: a Python loop per ray could not come close
    assert elapsed < 5.0


def _read_real_pcd() -> np.ndarray:
    raw = REAL_PCD.read_bytes()
    head, _, body = raw.partition(b"DATA binary\n")
    fields = {
        line.split()[0].decode(): line.split()[1:]
        for line in head.splitlines()
        if line and not line.startswith(b"#")
    }
    names = [f.decode() for f in fields["FIELDS"]]
    sizes = [int(s) for s in fields["SIZE"]]
    types = [t.decode() for t in fields["TYPE"]]
    kinds = {"F": "f", "U": "u", "I": "i"}
    dtype = np.dtype([(n, f"<{kinds[t]}{s}") for n, s, t in zip(names, sizes, types, strict=True)])
    n = int(fields["POINTS"][0])
    return np.frombuffer(body[: n * dtype.itemsize], dtype=dtype)


def test_simulated_scan_structure_matches_the_real_vlp16() -> None:
    real = _read_real_pcd()
    channels, per_ring = np.unique(real["channel"], return_counts=True)
    ring0 = real[real["channel"] == channels[np.argmax(per_ring)]]
    step_deg = float(np.degrees(np.median(np.diff(np.sort(ring0["azimuth"])))))
    real_cols = round(360.0 / step_deg)

    cfg = SimConfig()
    world = generate_world(cfg, 0)
    lidar = Lidar(world, cfg)
    xy = np.asarray(world.gates[0][0])
    z = float(world.ground_at(xy))
    scan = lidar.sweep(
        _static_poses(lidar, float(xy[0]), float(xy[1]), z), np.random.default_rng(0)
    )
    sim_rings, sim_per_ring = np.unique(scan.points["ring"], return_counts=True)

    # same ring layout: 16 lasers, ids 0..15 sorted by elevation (the real scan lacks ring 0)
    assert len(channels) <= len(sim_rings) == 16
    assert channels.max() < len(sim_rings)
    # same azimuth resolution: columns per revolution
    assert lidar.n_cols == real_cols
    assert per_ring.max() <= lidar.n_cols and sim_per_ring.max() <= lidar.n_cols
    assert sim_per_ring.max() >= 0.8 * per_ring.max()
    # same elevations per ring, within the real unit's calibration spread
    p = scan.points
    sim_el = np.degrees(np.arctan2(p["z"], np.hypot(p["x"], p["y"])))
    for ch in channels:
        real_el = float(np.degrees(np.median(real["elevation"][real["channel"] == ch])))
        assert abs(float(np.median(sim_el[p["ring"] == ch])) - real_el) < 0.3


def test_noise_and_dropout_follow_the_config() -> None:
    world = _wall_world()
    exact = Lidar(world, EXACT)
    noisy_cfg = dataclasses.replace(EXACT, range_noise_m=0.02, dropout=0.1)
    noisy = Lidar(world, noisy_cfg)
    poses = _static_poses(exact, 10.0, 20.0, 0.0)
    a = exact.sweep(poses, np.random.default_rng(0)).points
    b = noisy.sweep(poses, np.random.default_rng(0)).points
    assert 0.8 * len(a) < len(b) < 0.95 * len(a)
    ra = np.hypot(np.hypot(a["x"], a["y"]), a["z"])
    assert ra.min() >= EXACT.min_range_m
    # ground returns of the lowest ring: constant range without noise, ~2 cm spread with it
    lo_a = ra[a["ring"] == 0]
    rb = np.hypot(np.hypot(b["x"], b["y"]), b["z"])
    lo_b = rb[b["ring"] == 0]
    assert float(np.std(lo_a)) < 1e-4
    assert 0.01 < float(np.std(lo_b)) < 0.03


def _flat_world(n: int = 400, res: float = 0.1) -> World:
    return World(
        origin=np.zeros(2),
        resolution=res,
        ground=np.zeros((n, n), dtype=np.float32),
        lo=np.zeros((n, n), dtype=np.float32),
        hi=np.zeros((n, n), dtype=np.float32),
        material=np.zeros((n, n), dtype=np.uint8),
    )


def _rot_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll): the ZYX Euler convention of the ground truth."""
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (np.cos, np.sin))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def _beams(lidar: Lidar, p: np.ndarray) -> np.ndarray:
    """The nominal sensor-frame unit direction of each point's beam (from its ring and time)."""
    col = np.round(p["time"].astype(np.float64) * EXACT.rate_hz * lidar.n_cols).astype(int)
    az = -2 * np.pi * col / lidar.n_cols
    el = lidar.el[p["ring"].astype(int)]
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


@pytest.mark.parametrize(
    ("pitch_deg", "roll_deg", "yaw_deg"),
    [(3.0, 0.0, 0.0), (-3.0, 0.0, 0.0), (0.0, 3.0, 0.0), (2.0, -3.0, 20.0)],
)
def test_tilted_sensor_ranges_are_exact_against_a_wall_and_the_ground(
    pitch_deg: float, roll_deg: float, yaw_deg: float
) -> None:
    """Every return of a tilted sensor lies where the true 3-D ray meets the wall or the ground.

    The sensor sits level on the base at (lidar_x, 0, lidar_height); the base is tilted by
    ZYX Euler angles. Each point must be its beam's nominal direction times the true range
    (rigid), and that range must be the exact distance along the world ray to the first of
    the ground plane z = 0 and the wall face x = 20 m (0 <= z <= 3 m).
    """
    lidar = Lidar(_wall_world(), EXACT)
    yaw, pitch, roll = np.radians([yaw_deg, pitch_deg, roll_deg])
    base = np.array([10.0, 20.0, 0.0])
    poses = np.tile([*base, yaw, pitch, roll], (lidar.n_cols, 1))
    p = lidar.sweep(poses, np.random.default_rng(0)).points
    xyz = np.stack([p["x"], p["y"], p["z"]], axis=1).astype(np.float64)
    rng3 = np.linalg.norm(xyz, axis=1)
    d_s = _beams(lidar, p)
    # rigid: each point lies on its own nominal beam
    np.testing.assert_allclose(xyz, rng3[:, None] * d_s, atol=1e-4)

    rot = _rot_zyx(float(yaw), float(pitch), float(roll))
    o = base + rot @ np.array([EXACT.lidar_x_m, 0.0, EXACT.lidar_height_m])
    # every beam of the sweep, hit or not
    beams = np.zeros(lidar.n_cols * 16, dtype=p.dtype)
    beams["time"] = np.repeat(np.arange(lidar.n_cols) / lidar.n_cols / EXACT.rate_hz, 16)
    beams["ring"] = np.tile(np.arange(16), lidar.n_cols)
    d_w = _beams(lidar, beams) @ rot.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d_w[:, 2] < 0, -o[2] / d_w[:, 2], np.inf)
        t_wall = np.where(d_w[:, 0] > 0, (WALL_X - o[0]) / d_w[:, 0], np.inf)
    at_wall = o + np.where(np.isfinite(t_wall), t_wall, 0.0)[:, None] * d_w
    off = np.abs(at_wall[:, 1] - 20.0)
    # the face spans 0 <= z <= 3 m and |y - 20| <= 19.5 m; leave out beams that graze its edges
    meets = np.isfinite(t_wall) & (at_wall[:, 2] > 0.05) & (at_wall[:, 2] < WALL_TOP - 0.05)
    meets &= off < 19.4
    misses = ~np.isfinite(t_wall) | (at_wall[:, 2] > WALL_TOP + 0.05) | (off > 19.6)
    misses |= at_wall[:, 2] < -0.05
    expected = np.where(meets, np.minimum(t_wall, t_ground), t_ground)
    clear = meets | misses
    # a return exactly for the beams whose true range lies within the sensor's limits
    seen = (expected >= EXACT.min_range_m) & (expected <= EXACT.max_range_m)
    beam_id = np.round(p["time"] * EXACT.rate_hz * lidar.n_cols).astype(int) * 16 + p["ring"]
    returned = np.zeros(len(beams), dtype=bool)
    returned[beam_id] = True
    assert np.array_equal(returned[clear], seen[clear])
    assert (clear & meets & (t_wall < t_ground)).sum() > 1000
    assert (clear & ~meets & seen).sum() > 1000
    ok = clear[beam_id]
    err = np.abs(rng3[ok] - expected[beam_id[ok]])
    assert float(err.max()) < 0.01, float(err.max())


def test_level_sensor_over_flat_ground_sees_each_ring_at_its_distance() -> None:
    lidar = Lidar(_flat_world(), EXACT)
    p = lidar.sweep(_static_poses(lidar, 20.0, 20.0, 0.0), np.random.default_rng(0)).points
    h = EXACT.lidar_height_m
    down = np.flatnonzero(lidar.el < 0)
    # every downward ring returns in every column, upward rings see only sky
    assert set(np.unique(p["ring"])) == set(down)
    for k in down:
        q = p[p["ring"] == k]
        assert len(q) == lidar.n_cols
        el = float(lidar.el[k])
        rng3 = np.sqrt(q["x"].astype(np.float64) ** 2 + q["y"] ** 2 + q["z"] ** 2)
        np.testing.assert_allclose(rng3, h / np.sin(-el), rtol=1e-5)
        np.testing.assert_allclose(np.hypot(q["x"], q["y"]), h / np.tan(-el), rtol=1e-5)
        np.testing.assert_allclose(q["z"], -h, atol=1e-5)


def test_under_a_roof_the_underside_and_the_far_wall_are_at_the_right_range() -> None:
    """Rays under an overhang (which may stride under it) meet its underside exactly."""
    w = _wall_world()
    roof_lo, roof_hi = 2.5, 2.75
    ix = int(WALL_X / w.resolution)
    w.lo[5:-5, 5:ix] = roof_lo
    w.hi[5:-5, 5:ix] = roof_hi
    w.material[5:-5, 5:ix] = Material.BUILDING
    lidar = Lidar(w, EXACT)
    pitch = np.radians(2.0)
    base = np.array([10.0, 20.0, 0.0])
    poses = np.tile([*base, 0.0, pitch, 0.0], (lidar.n_cols, 1))
    p = lidar.sweep(poses, np.random.default_rng(0)).points
    rng3 = np.sqrt(p["x"].astype(np.float64) ** 2 + p["y"] ** 2 + p["z"] ** 2)
    rot = _rot_zyx(0.0, float(pitch), 0.0)
    o = base + rot @ np.array([EXACT.lidar_x_m, 0.0, EXACT.lidar_height_m])
    d_w = _beams(lidar, p) @ rot.T
    # beams towards the wall (within 30 deg of +x): the roof, the wall or the ground
    ahead = d_w[:, 0] > np.cos(np.radians(30.0)) * np.hypot(d_w[:, 0], d_w[:, 1])
    with np.errstate(divide="ignore"):
        t_roof = np.where(d_w[:, 2] > 0, (roof_lo - o[2]) / d_w[:, 2], np.inf)
        t_ground = np.where(d_w[:, 2] < 0, -o[2] / d_w[:, 2], np.inf)
    t_wall = (WALL_X - o[0]) / d_w[:, 0]
    expected = np.minimum(np.minimum(t_roof, t_ground), t_wall)
    roof_hits = ahead & (t_roof < t_wall)
    assert roof_hits.sum() > 500 and (ahead & (t_wall < np.minimum(t_roof, t_ground))).sum() > 500
    np.testing.assert_allclose(rng3[ahead], expected[ahead], atol=1e-3)
    assert np.all(p["intensity"][roof_hits] > 40)  # building, not ground
