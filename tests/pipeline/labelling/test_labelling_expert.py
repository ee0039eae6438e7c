"""The driven path after an anchor, resampled by arc length (``expert_segments``)."""

from __future__ import annotations

import numpy as np

from pipeline.labelling.anchors import expert_segments

NS = 1_000_000_000


def _drive_with_stop(jitter_m: float) -> tuple[np.ndarray, np.ndarray]:
    """1 m/s along x for 10 s, a 20 s stop with pose jitter, then 15 s more, at 10 Hz."""
    rng = np.random.default_rng(0)
    x = np.concatenate([np.arange(100) * 0.1, np.full(200, 10.0), 10.0 + np.arange(150) * 0.1])
    xy = np.stack([x, np.zeros_like(x)], axis=1)
    xy[100:300] += rng.normal(0.0, jitter_m, size=(200, 2))
    stamps = (np.arange(len(x)) * NS // 10).astype(np.int64)
    return stamps, np.concatenate([xy, np.zeros((len(x), 1))], axis=1)


def test_a_stop_with_jitter_adds_no_arc() -> None:
    stamps, xyz = _drive_with_stop(jitter_m=0.01)
    wp, dt, _ = expert_segments(stamps, xyz, stamps[[50]], max_arc_m=15.0, horizon=16)
    path = np.concatenate([xyz[50:51, :2], wp[0]])
    chords = np.linalg.norm(np.diff(path, axis=0), axis=1)
    # 200 jittered poses of 1 cm would add ~2.5 m of arc and squeeze one chord to ~0
    assert chords.min() > 0.85, chords.round(3)
    assert chords.max() < 15.0 / 16 * 1.05, chords.round(3)
    # the waypoint after the stop is reached after the stop
    assert dt[0, -1] > 20.0


def test_a_clean_path_is_resampled_exactly() -> None:
    stamps, xyz = _drive_with_stop(jitter_m=0.0)
    wp, _, _ = expert_segments(stamps, xyz, stamps[[0]], max_arc_m=15.0, horizon=16)
    np.testing.assert_allclose(wp[0, :, 0], 15.0 * np.arange(1, 17) / 16, atol=1e-9)
    np.testing.assert_allclose(wp[0, :, 1], 0.0, atol=1e-12)
