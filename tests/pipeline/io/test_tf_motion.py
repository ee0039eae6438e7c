"""Motion from TF: a direct edge, chains of any depth (static and moving edges, either
direction), and stamps kept as integer nanoseconds."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from pipeline.io.motion import TfCollector

T0 = 1_700_000_000_123_456_789  # a stamp float64 cannot hold to the nanosecond


def _tf(parent: str, child: str, stamp: int, xyz: tuple[float, ...], yaw: float) -> NS:
    return NS(
        header=NS(frame_id=parent, stamp=NS(sec=stamp // 10**9, nanosec=stamp % 10**9)),
        child_frame_id=child,
        transform=NS(
            translation=NS(x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=NS(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        ),
    )


def _msg(*transforms: NS) -> NS:
    return NS(transforms=list(transforms))


def _yaw(cols: dict[str, np.ndarray]) -> np.ndarray:
    return 2 * np.arctan2(cols["qz"], cols["qw"])


def _drive(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """odom -> base_footprint: an arc, x, y and yaw at times ``t_s``."""
    return 2.0 * np.sin(0.3 * t_s), 1.0 - np.cos(0.3 * t_s), 0.3 * t_s


def test_a_direct_edge_keeps_its_integer_stamps() -> None:
    tf = TfCollector("/odom", "base_link")
    stamps = [T0 + k * 20_000_001 for k in range(50)]
    for k, s in enumerate(stamps):
        tf.add_tf(_msg(_tf("odom", "/base_link", s, (0.1 * k, 0.0, 0.0), 0.0)))
    cols = tf.derived_odometry()
    assert cols["stamp_ns"].dtype == np.int64
    np.testing.assert_array_equal(cols["stamp_ns"], np.array(stamps, dtype=np.int64))
    np.testing.assert_allclose(cols["vx"], 0.1 / 0.020000001, rtol=1e-6)
    assert tf.chain == ["odom", "base_link"]


def test_a_chain_with_a_static_link_composes_to_the_base() -> None:
    """odom -> base_footprint moving, base_footprint -> base_link on /tf_static (a lever
    arm and a turn): base_link's pose is their product at the moving edge's stamps."""
    tf = TfCollector("odom", "base_link")
    tf.add_static(_msg(_tf("base_footprint", "base_link", 0, (0.2, 0.0, 0.3), 0.5)))
    t = np.arange(100) * 0.02
    x, y, yaw = _drive(t)
    for k in range(len(t)):
        stamp = T0 + int(np.rint(t[k] * 1e9))
        tf.add_tf(_msg(_tf("odom", "base_footprint", stamp, (x[k], y[k], 0.0), yaw[k])))
    cols = tf.derived_odometry()
    assert tf.chain == ["odom", "base_footprint", "base_link"]
    assert len(cols["stamp_ns"]) == len(t) and cols["stamp_ns"][0] == T0
    np.testing.assert_allclose(cols["x"], x + 0.2 * np.cos(yaw), atol=1e-9)
    np.testing.assert_allclose(cols["y"], y + 0.2 * np.sin(yaw), atol=1e-9)
    np.testing.assert_allclose(cols["z"], 0.3, atol=1e-12)
    np.testing.assert_allclose(np.unwrap(_yaw(cols)), yaw + 0.5, atol=1e-9)
    # the static link is an extrinsic in tf_static.json; the moving edge is not
    edges = {(s["parent"], s["child"]) for s in tf.static_transforms()}
    assert edges == {("base_footprint", "base_link")}


@pytest.mark.parametrize("inverted", [False, True])
def test_two_moving_edges_and_a_reversed_one(inverted: bool) -> None:
    """map -> odom at 5 Hz, odom -> base_link at 50 Hz (or published the other way round,
    base_link -> odom), asked for map -> base_link: composed at the 50 Hz stamps, the
    5 Hz edge interpolated, the stamps outside it dropped."""
    tf = TfCollector("map", "base_link")
    slow = np.arange(11) * 0.2  # 0 .. 2 s
    fast = np.arange(0, 2.2, 0.02)  # runs 0.18 s past the slow edge
    for s in slow:  # map -> odom: a slow drift in x
        stamp = T0 + int(np.rint(s * 1e9))
        tf.add_tf(_msg(_tf("map", "odom", stamp, (0.05 * s, 0.0, 0.0), 0.0)))
    x, y, yaw = _drive(fast)
    for k, s in enumerate(fast):
        stamp = T0 + int(np.rint(s * 1e9))
        if not inverted:
            tf.add_tf(_msg(_tf("odom", "base_link", stamp, (x[k], y[k], 0.0), yaw[k])))
        else:  # the inverse transform, base_link -> odom
            c, sn = math.cos(yaw[k]), math.sin(yaw[k])
            ix, iy = -(c * x[k] + sn * y[k]), -(-sn * x[k] + c * y[k])
            tf.add_tf(_msg(_tf("base_link", "odom", stamp, (ix, iy, 0.0), -yaw[k])))
    cols = tf.derived_odometry()
    assert tf.chain == ["map", "odom", "base_link"]
    inside = fast <= 2.0 + 1e-9
    assert len(cols["stamp_ns"]) == int(inside.sum())
    t = (cols["stamp_ns"] - T0) * 1e-9
    np.testing.assert_allclose(cols["x"], x[inside] + 0.05 * t, atol=1e-9)
    np.testing.assert_allclose(cols["y"], y[inside], atol=1e-9)
    np.testing.assert_allclose(np.unwrap(_yaw(cols)), yaw[inside], atol=1e-9)


def test_no_chain_between_the_frames_gives_no_odometry() -> None:
    tf = TfCollector("odom", "base_link")
    tf.add_tf(_msg(_tf("map", "odom", T0, (0.0, 0.0, 0.0), 0.0)))
    tf.add_tf(_msg(_tf("map", "odom", T0 + 10**8, (1.0, 0.0, 0.0), 0.0)))
    cols = tf.derived_odometry()
    assert cols["stamp_ns"].shape == (0,)
