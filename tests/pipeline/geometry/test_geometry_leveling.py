from __future__ import annotations

import numpy as np

from pipeline.geometry.leveling import leveling_transform
from pipeline.geometry.transforms import transform_points


def test_leveling_removes_a_constant_tilt_and_keeps_the_start() -> None:
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(0, 1.0, (500, 2)), axis=0)
    z = 0.06 * xy[:, 0] - 0.03 * xy[:, 1]
    pos = np.column_stack([xy, z])
    pos -= pos[0]
    t = leveling_transform(pos, min_extent_m=2.0)
    lev = transform_points(t, pos)
    np.testing.assert_allclose(lev[0], pos[0], atol=1e-12)
    assert np.std(lev[:, 2]) < 1e-6 < np.std(pos[:, 2])
    # distances are kept: it is a rotation
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(lev, axis=0), axis=1), np.linalg.norm(np.diff(pos, axis=0), axis=1)
    )


def test_leveling_leaves_directions_the_path_does_not_span() -> None:
    x = np.linspace(0, 40, 200)
    pos = np.column_stack([x, 0.001 * np.sin(x), 0.05 * x])  # a straight climb
    t = leveling_transform(pos, min_extent_m=2.0)
    lev = transform_points(t, pos)
    assert np.std(lev[:, 2]) < 1e-3
    # the axis of the tilt is y: x-z plane rotation only
    np.testing.assert_allclose(t[1, :3], [0, 1, 0], atol=1e-6)
    short = np.column_stack([x * 0.01, np.zeros_like(x), 0.05 * x])
    np.testing.assert_array_equal(leveling_transform(short, min_extent_m=2.0), np.eye(4))
