from __future__ import annotations

import time

import numpy as np
import pytest

from drift import metrics as M


def _line(goal: tuple[float, float], m: int = 16) -> np.ndarray:
    return M.straight_line(np.array([goal], dtype=float), m)


def test_constant_speed_line_has_zero_jerk() -> None:
    assert np.allclose(M.jerk(_line((8.0, 2.0)), 0.1), 0.0, atol=1e-9)
    # a constant-acceleration path (x = t^2) has zero third difference too
    t = np.arange(1, 17, dtype=float)
    assert np.allclose(M.jerk(np.stack([t**2, 0 * t], -1)[None], 0.1), 0.0, atol=1e-6)
    # a cubic x = t^3 has Δ³x = 6 everywhere: 6 / dt^3
    assert np.allclose(M.jerk(np.stack([t**3, 0 * t], -1)[None], 0.5), 6.0 / 0.125)


def test_fde_known_offset() -> None:
    pred = _line((10.0, 0.0))
    assert np.allclose(M.fde(pred, np.array([[10.0, 0.0]])), 0.0)
    assert np.allclose(M.fde(pred, np.array([[13.0, 4.0]])), 5.0)


def test_length_factor_known_path() -> None:
    gt = _line((10.0, 0.0))
    # a detour through (5, 5): length 2 * sqrt(50)
    via = np.concatenate([_line((5.0, 5.0), 8)[0], (_line((5.0, -5.0), 8)[0] + [5.0, 5.0])])[None]
    lf = M.length_factor(via, gt)
    assert np.allclose(lf, 100 * 2 * np.sqrt(50) / 10)
    assert np.allclose(M.path_length(gt), 10.0)  # origin segment included


def test_grazing_point_collides_at_03() -> None:
    path = _line((10.0, 0.0))
    obst = [np.array([[5.03, 0.2, 0.5]])]  # 0.2 m from the path, between waypoints
    assert M.collisions(path, obst, 0.3).tolist() == [True]
    assert M.collisions(path, [np.array([[5.03, 0.35, 0.5]])], 0.3).tolist() == [False]
    assert M.collisions(path, [np.zeros((0, 3))], 0.3).tolist() == [False]


def test_first_hit_is_the_brute_force_answer() -> None:
    """The hit test only builds its tree over the points near the path: the first hit
    is the one that checking every densified point against every obstacle point gives,
    for paths of every shape and for points just inside and outside the radius."""
    from pipeline.geometry.obstacles import densify, first_hit

    rng = np.random.default_rng(11)
    radius, step = 0.3, 0.05
    for case in range(300):
        path = np.cumsum(rng.normal(0.0, 1.0, (17, 2)), axis=0)
        path[0] = 0.0
        pts = rng.uniform(-12.0, 12.0, (int(rng.integers(1, 400)), 2))
        dense = densify(path, step)
        if case % 3 == 0:  # points at nearly the radius from a densified point
            at = dense[rng.integers(0, len(dense), 20)]
            ang = rng.uniform(0.0, 2 * np.pi, 20)
            rad = radius + rng.choice([-1e-9, 1e-9, -1e-4, 1e-4], 20)
            pts = np.concatenate([pts, at + rad[:, None] * np.c_[np.cos(ang), np.sin(ang)]])
        d = np.linalg.norm(dense[:, None, :] - pts[None, :, :], axis=-1).min(axis=1)
        hit = np.flatnonzero(d < radius)
        got = first_hit(path, pts, radius, step)
        if len(hit) == 0:
            assert got is None, case
        else:
            assert got is not None and np.array_equal(got, dense[hit[0]]), case


def test_densify_spacing() -> None:
    pts = M.densify(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.12]]), 0.05)
    gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert gaps.max() <= 0.05 + 1e-9 and np.allclose(pts[-1], [1.0, 0.12])


def test_summary_and_sanity_checks() -> None:
    goal = np.array([[10.0, 0.0], [10.0, 0.0]])
    gt = np.stack(
        [_line((5.0, 2.0), 8)[0].tolist() + (_line((5.0, -2.0), 8)[0] + [5, 2]).tolist()] * 2
    )
    obst = [np.array([[5.0, 0.0, 0.5]]), np.zeros((0, 3))]
    cfg = M.MetricsConfig()
    s = M.sanity_ground_truth(gt, goal, obst, cfg)
    assert s["FDE"] == 0.0 and s["PCR"] == 0.0 and s["ISR"] == 100.0 and s["n"] == 2
    assert s["jerk_dt"] == 0.1
    line = M.sanity_straight_line(gt, goal, obst, cfg)
    assert line["PCR"] == 50.0 and line["ISR"] == 50.0 and line["LF"] < 100.0
    with pytest.raises(ValueError, match="no samples"):
        M.summarize({"fde": np.zeros(0), "lf": np.zeros(0)})


def test_obstacle_band() -> None:
    xyz = np.array([[1, 0, 0.0], [1, 0, 0.5], [1, 0, 3.0]])
    assert M.obstacle_band(xyz, M.MetricsConfig()).tolist() == [[1, 0, 0.5]]


def test_latency_is_the_median() -> None:
    calls = iter([0.0] * 3 + [0.001, 0.02, 0.001])

    def plan() -> None:
        time.sleep(next(calls))

    assert 0.001 <= M.latency(plan, runs=3, warmup=3) < 0.015


def test_obstacle_band_removes_sloped_ground_keeps_posts() -> None:
    from drift.metrics import MetricsConfig, obstacle_band

    # ground rising 0.1 m per metre ahead (0.6 m high at x = 6 m, far above a base_link band)
    gx, gy = np.meshgrid(np.arange(-8.0, 8.0, 0.25), np.arange(-8.0, 8.0, 0.25))
    ground = np.stack([gx.ravel(), gy.ravel(), 0.1 * gx.ravel()], axis=1)
    # a post at (6, 0) standing 1 m tall on that slope
    post = np.stack([np.full(5, 6.0), np.zeros(5), 0.6 + np.linspace(0.3, 1.0, 5)], axis=1)
    obst = obstacle_band(np.vstack([ground, post]), MetricsConfig())
    assert len(obst) == len(post)
    np.testing.assert_allclose(np.sort(obst[:, 2]), np.sort(post[:, 2]))


def test_against_straight_line_splits_by_where_the_line_collides() -> None:
    goal = np.array([[10.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 0.0]])
    post = np.array([[5.0, 0.0, 0.5]])
    obst = [post, post, np.zeros((0, 3)), np.zeros((0, 3))]
    # samples 0, 1: the line hits the post; the planner avoids it in 1 only
    collided = np.array([True, False, False, True])
    out = M.against_straight_line(collided, goal, obst)
    assert out == {"line_PCR": 50.0, "PCR_line_hits": 50.0, "PCR_line_clear": 50.0}
    none = M.against_straight_line(collided[2:], goal[2:], obst[2:])
    assert none["PCR_line_hits"] is None and none["line_PCR"] == 0.0
