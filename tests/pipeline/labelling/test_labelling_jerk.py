from __future__ import annotations

import numpy as np

from pipeline.labelling.anchors import driven_jerk

NS = 1_000_000_000


def _track(y_of_t, seconds: float = 30.0, hz: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, seconds, 1.0 / hz)
    return (t * NS).astype(np.int64), np.stack([1.0 * t, y_of_t(t)], axis=1)


def test_straight_constant_speed_has_no_jerk() -> None:
    stamps, xy = _track(lambda t: np.zeros_like(t))
    j = driven_jerk(stamps, xy, np.array([2 * NS]), np.array([20 * NS]), 10.0)
    assert abs(j[0]) < 1e-6


def test_swerve_matches_analytic_jerk() -> None:
    amp, omega = 0.5, 2 * np.pi * 0.5  # a 0.5 m swerve at 0.5 Hz
    stamps, xy = _track(lambda t: amp * np.sin(omega * t))
    j = driven_jerk(stamps, xy, np.array([2 * NS]), np.array([22 * NS]), 10.0)
    expected = amp * omega**3 * 2 / np.pi  # mean |y'''| of a sine
    assert j[0] > 5.0  # flagged by the default threshold
    assert abs(j[0] - expected) / expected < 0.1


def test_window_outside_the_log_is_nan() -> None:
    stamps, xy = _track(lambda t: np.zeros_like(t), seconds=5.0)
    j = driven_jerk(stamps, xy, np.array([100 * NS]), np.array([120 * NS]), 10.0)
    assert np.isnan(j[0])
