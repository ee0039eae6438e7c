from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scene_factory import lidar_extrinsic, planar_pose

from pipeline.errors import MissingDataError
from pipeline.geometry.transforms import (
    interpolate_poses,
    matrix_to_quat,
    quat_from_yaw,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    se2_compose,
    se2_inverse,
    se3,
    se3_compose,
    se3_inverse,
    se3_parts,
    slerp,
    static_transform,
    transform_points,
    wrap_angle,
    yaw_of,
)
from pipeline.grids.occupancy_map import OccupancyMap
from pipeline.io.extracted import StaticTransform

finite = st.floats(-50, 50, allow_nan=False)
quat_st = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(
    lambda q: float(np.linalg.norm(q)) > 0.1
)
pose_st = st.tuples(st.tuples(finite, finite, finite), quat_st)
se2_st = st.tuples(finite, finite, st.floats(-10, 10, allow_nan=False))


def _t(p: tuple[tuple[float, float, float], tuple[float, ...]]) -> np.ndarray:
    return se3(np.array(p[0]), np.array(p[1]))


@settings(max_examples=60, deadline=None)
@given(pose_st, pose_st)
def test_se3_compose_invert_round_trip(a: tuple, b: tuple) -> None:  # type: ignore[type-arg]
    ta, tb = _t(a), _t(b)
    np.testing.assert_allclose(se3_compose(se3_inverse(ta), ta), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(
        se3_inverse(se3_compose(ta, tb)), se3_inverse(tb) @ se3_inverse(ta), atol=1e-8
    )
    pos, q = se3_parts(ta)
    np.testing.assert_allclose(se3(pos, q), ta, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(quat_st)
def test_quaternion_matrix_round_trip(q: tuple[float, ...]) -> None:
    qn = quat_normalize(np.array(q))
    back = matrix_to_quat(quat_to_matrix(qn))
    # q and -q are the same rotation
    assert min(np.abs(back - qn).max(), np.abs(back + qn).max()) < 1e-9
    r = quat_to_matrix(qn)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(quat_st, quat_st)
def test_quat_multiply_matches_matrix_product(a: tuple[float, ...], b: tuple[float, ...]) -> None:
    qa, qb = quat_normalize(np.array(a)), quat_normalize(np.array(b))
    np.testing.assert_allclose(
        quat_to_matrix(quat_multiply(qa, qb)), quat_to_matrix(qa) @ quat_to_matrix(qb), atol=1e-9
    )


@settings(max_examples=60, deadline=None)
@given(se2_st, se2_st)
def test_se2_compose_invert_round_trip(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> None:
    pa_, pb = np.array(a), np.array(b)
    ident = se2_compose(se2_inverse(pa_), pa_)
    np.testing.assert_allclose(ident[:2], 0.0, atol=1e-9)
    assert abs(wrap_angle(ident[2])) < 1e-9
    # SE(2) agrees with SE(3) restricted to the plane
    c = se2_compose(pa_, pb)
    t = planar_pose(*pa_) @ planar_pose(*pb)
    np.testing.assert_allclose(c[:2], t[:2, 3], atol=1e-8)
    assert abs(wrap_angle(c[2] - yaw_of(se3_parts(t)[1]))) < 1e-8


def test_slerp_endpoints_and_midpoint() -> None:
    q0, q1 = quat_from_yaw(np.array(0.2)), quat_from_yaw(np.array(1.4))
    np.testing.assert_allclose(slerp(q0, q1, np.array(0.0)), q0, atol=1e-12)
    np.testing.assert_allclose(slerp(q0, q1, np.array(1.0)), q1, atol=1e-12)
    assert yaw_of(slerp(q0, q1, np.array(0.5))) == pytest.approx(0.8, abs=1e-12)
    # the short way round: from +170° to -170° passes 180°, not 0°
    qa, qb = quat_from_yaw(np.radians(170.0)), quat_from_yaw(np.radians(-170.0))
    assert abs(wrap_angle(yaw_of(slerp(qa, qb, np.array(0.5))) - np.pi)) < 1e-9
    # q and -q give the same interpolation
    np.testing.assert_allclose(
        quat_to_matrix(slerp(q0, -q1, np.array(0.3))),
        quat_to_matrix(slerp(q0, q1, np.array(0.3))),
        atol=1e-12,
    )


def test_interpolate_poses_vectorized_with_gaps_and_range() -> None:
    stamps = np.array([0, 100, 200, 500], dtype=np.int64) * 1_000_000  # ms -> ns
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [5, 0, 0]], dtype=float)
    q = quat_from_yaw(np.array([0.0, 0.1, 0.2, 0.5]))
    query = np.array([50, 100, 150, 350, -10, 600], dtype=np.int64) * 1_000_000
    out = interpolate_poses(stamps, pos, q, query)
    np.testing.assert_allclose(out.position[:4, 0], [0.5, 1.0, 1.5, 3.5])
    np.testing.assert_allclose(yaw_of(out.quat[:4]), [0.05, 0.1, 0.15, 0.35], atol=1e-12)
    np.testing.assert_allclose(out.gap_s[:4], [0.1, 0.0, 0.1, 0.3])
    assert out.inside.tolist() == [True, True, True, True, False, False]
    assert np.isnan(out.position[4:]).all() and np.isinf(out.gap_s[4:]).all()


def test_static_transform_chains_and_inverts() -> None:
    tfs = [
        StaticTransform("base_link", "plate", (0.1, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0)),
        StaticTransform(
            "plate", "velodyne", (0.0, 0.0, 0.4), tuple(quat_from_yaw(np.array(np.pi / 2)))
        ),  # type: ignore[arg-type]
    ]
    t = static_transform(tfs, "base_link", "/velodyne", "tf_static.json")
    np.testing.assert_allclose(t[:3, 3], [0.1, 0.0, 0.7])
    # x of the lidar points along +y of base_link
    np.testing.assert_allclose(
        transform_points(t, np.array([[1.0, 0, 0]])), [[0.1, 1.0, 0.7]], atol=1e-12
    )
    np.testing.assert_allclose(
        static_transform(tfs, "velodyne", "base_link", "x") @ t, np.eye(4), atol=1e-12
    )
    np.testing.assert_allclose(static_transform([], "base_link", "base_link", "x"), np.eye(4))


def test_static_transform_missing_link_raises() -> None:
    tfs = [StaticTransform("base_link", "imu", (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))]
    with pytest.raises(
        MissingDataError,
        match=r"tf_static.json: no static transform links 'os1_lidar' to 'base_link'",
    ):
        static_transform(tfs, "base_link", "os1_lidar", "tf_static.json")


def test_point_seen_from_two_poses_lands_in_same_cell() -> None:
    m = OccupancyMap(
        grid=np.zeros((200, 200), np.uint8),
        lethal=np.zeros((200, 200), bool),
        cost=np.zeros((200, 200), np.float32),
        origin=np.array([-10.0, -10.0]),
        resolution=0.1,
        inflation_m=0.4,
    )
    world = np.array([[3.37, -1.12, 0.8], [-6.51, 4.44, 0.3]])
    ext = lidar_extrinsic()
    cells = []
    for pose in (planar_pose(0.0, 0.0, 0.0), planar_pose(2.5, -3.0, 2.1)):
        t_world_lidar = pose @ ext
        seen = transform_points(se3_inverse(t_world_lidar), world)  # what the sensor measures
        cells.append(m.world_to_cell(transform_points(t_world_lidar, seen)[:, :2]))
    np.testing.assert_array_equal(cells[0], cells[1])
    np.testing.assert_array_equal(cells[0], [[88, 133], [144, 34]])
