from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.sim.api import occupancy_in_odom
from pipeline.sim.config import SimConfig
from pipeline.sim.robot import Drive, drive
from pipeline.sim.route import Clearance, Route, plan_route
from pipeline.sim.world import World, generate_world

CFG = SimConfig(duration_s=200.0)


@pytest.fixture(scope="module")
def setup() -> tuple[World, Clearance, Route, Drive]:
    world = generate_world(CFG, 0)
    cl = Clearance(world, CFG)
    route = plan_route(world, CFG, CFG.duration_s + 30, np.random.default_rng(1), clearance=cl)
    d = drive(world, route, cl, CFG, np.random.default_rng(2))
    return world, cl, route, d


def test_robot_obeys_its_limits(setup: tuple[World, Clearance, Route, Drive]) -> None:
    *_, d = setup
    dt = 1.0 / CFG.odom_hz
    assert d.v.max() <= CFG.max_speed_mps + 1e-9
    assert d.v.min() >= 0.0
    assert np.abs(d.w).max() <= CFG.max_yaw_rate_rps + 1e-9
    acc = np.diff(d.v) / dt
    assert acc.max() <= CFG.max_accel_mps2 + 1e-6
    assert acc.min() >= -CFG.max_decel_mps2 - 1e-6
    assert np.abs(np.diff(d.w) / dt).max() <= CFG.max_yaw_accel_rps2 + 1e-6
    # it drives like an operator: about 1 m/s most of the time
    assert 0.5 < float(np.mean(d.v)) <= CFG.max_speed_mps


def test_robot_never_enters_an_obstacle(setup: tuple[World, Clearance, Route, Drive]) -> None:
    _, cl, route, d = setup
    clear = cl.at(np.stack([d.x, d.y], axis=1))
    assert float(clear.min()) >= CFG.robot_radius_m
    assert float(cl.at(route.xy).min()) > CFG.robot_radius_m


def test_route_passes_narrow_places_and_has_detours_and_swerves(
    setup: tuple[World, Clearance, Route, Drive],
) -> None:
    world, _cl, route, d = setup
    kinds = {k for k, _ in route.events}
    assert {"detour", "swerve"} <= kinds
    pos = np.stack([d.x, d.y], axis=1)
    near = [np.hypot(*(pos - np.asarray(p.center)).T).min() for p in world.passages]
    assert min(near) < 0.5  # the drive goes through at least one passage or doorway
    # a hard swerve shows as a fast swing of the yaw rate
    assert np.abs(d.w).max() > 0.8 * CFG.max_yaw_rate_rps


def test_odometry_agrees_at_start_then_drifts(setup: tuple[World, Clearance, Route, Drive]) -> None:
    *_, d = setup
    x, y, z, yaw = d.truth_in_odom()
    assert (x[0], y[0], z[0], yaw[0]) == (0.0, 0.0, 0.0, 0.0)
    assert (d.odom_x[0], d.odom_y[0], d.odom_yaw[0]) == (0.0, 0.0, 0.0)
    err = np.hypot(x - d.odom_x, y - d.odom_y)
    assert err[: int(CFG.odom_hz)].max() < 0.05
    # realistic drift over a few minutes (the maximum: a wander that comes back near its
    # start takes the scale error back with it)
    assert 0.2 < float(err.max()) < 6.0


def test_drive_is_deterministic_and_drift_follows_its_params() -> None:
    cfg = dataclasses.replace(CFG, duration_s=20.0)
    world = generate_world(cfg, 0)
    cl = Clearance(world, cfg)
    route = plan_route(world, cfg, 40.0, np.random.default_rng(1), clearance=cl)
    a = drive(world, route, cl, cfg, np.random.default_rng(2))
    b = drive(world, route, cl, cfg, np.random.default_rng(2))
    np.testing.assert_array_equal(a.odom_x, b.odom_x)
    exact = dataclasses.replace(
        cfg,
        odom_scale_sigma=0.0,
        yaw_bias_sigma_rps=0.0,
        yaw_bias_walk_rps_sqrt_s=0.0,
        odom_speed_noise_mps=0.0,
        odom_yaw_rate_noise_rps=0.0,
    )
    c = drive(world, route, cl, exact, np.random.default_rng(2))
    x, y, _, _ = c.truth_in_odom()
    # without noise the odometry integrates the true twist: it stays on the truth
    assert np.hypot(x - c.odom_x, y - c.odom_y).max() < 0.02


@pytest.mark.parametrize("quarter_turns", [0, 1, 2, 3])
def test_occupancy_side_file_is_the_world_in_the_odom_frame(
    setup: tuple[World, Clearance, Route, Drive], quarter_turns: int
) -> None:
    world, *_, d = setup
    yaw = d.yaw.copy()
    yaw[0] = quarter_turns * np.pi / 2
    turned = dataclasses.replace(d, yaw=yaw)
    grid, origin = occupancy_in_odom(world, CFG, turned)
    x0, y0, _, yaw0 = turned.start
    rng = np.random.default_rng(quarter_turns)
    blocked = world.blocked(CFG.band_low_m, CFG.band_high_m)
    # sample cell centres of the world, half of them occupied
    occ = np.argwhere(blocked)
    free = np.argwhere(~blocked)
    pick = np.concatenate(
        [occ[rng.integers(0, len(occ), 500)], free[rng.integers(0, len(free), 500)]]
    )
    pw = world.origin + (pick[:, ::-1] + 0.5) * world.resolution
    c, s = np.cos(yaw0), np.sin(yaw0)
    rel = pw - [x0, y0]
    po = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    ij = np.floor((po - origin) / world.resolution).astype(int)
    assert grid.shape == (world.shape if quarter_turns % 2 == 0 else world.shape[::-1])
    np.testing.assert_array_equal(grid[ij[:, 1], ij[:, 0]] == 100, blocked[pick[:, 0], pick[:, 1]])
