"""Loop closure: the pose graph, the corrections, and a drifted loop pulled back by ICP."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from pipeline.geometry import loop_closure as LC
from pipeline.geometry.transforms import se3, se3_compose, se3_parts


def _yaw_q(yaw: np.ndarray) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([0 * yaw, 0 * yaw, np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    return se3(np.array([x, y, 0.0]), _yaw_q(np.array(yaw)))


def test_apply_corrections_composes_a_planar_transform_with_each_pose() -> None:
    rng = np.random.default_rng(0)
    n = 7
    pos = rng.normal(0, 5, (n, 3))
    q = rng.normal(0, 1, (n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    stamps = np.arange(n) * 10**9
    corr = np.array([[0.5, -1.0, 0.3], [0.5, -1.0, 0.3]])
    new_pos, new_q = LC.apply_corrections(stamps, pos, q, np.array([0, 6 * 10**9]), corr)
    c = _pose(0.5, -1.0, 0.3)
    for k in range(n):
        want_p, want_q = se3_parts(se3_compose(c, se3(pos[k], q[k])))
        np.testing.assert_allclose(new_pos[k], want_p, atol=1e-12)
        # a quaternion and its negative are one rotation
        assert min(np.abs(new_q[k] - want_q).max(), np.abs(new_q[k] + want_q).max()) < 1e-12


def test_corrections_are_interpolated_in_time_and_held_at_the_ends() -> None:
    pos = np.zeros((4, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    stamps = np.array([-5, 0, 5, 20]) * 10**9
    corr = np.array([[0.0, 0.0, 0.0], [2.0, 4.0, 0.0]])
    new_pos, _ = LC.apply_corrections(stamps, pos, q, np.array([0, 10]) * 10**9, corr)
    np.testing.assert_allclose(new_pos[:, :2], [[0, 0], [0, 0], [1, 2], [2, 4]])


def test_the_pose_graph_spreads_a_loop_error_over_the_drive() -> None:
    """A square driven with a heading bias: the loop edge closes it, odometry keeps shape."""
    true = [(0.0, 0.0, 0.0)]
    for _side in range(4):
        for _ in range(10):
            x, y, th = true[-1]
            true.append((x + np.cos(th), y + np.sin(th), th))
        true[-1] = (true[-1][0], true[-1][1], true[-1][2] + np.pi / 2)
    true_x = np.array(true)
    # odometry with a yaw bias of 0.5 degrees per step
    odo = [np.zeros(3)]
    for i in range(len(true_x) - 1):
        z = LC._relative(true_x[i], true_x[i + 1])
        z[2] += np.radians(0.5)
        xi = odo[-1]
        c, s = np.cos(xi[2]), np.sin(xi[2])
        odo.append(np.array([xi[0] + c * z[0] - s * z[1], xi[1] + s * z[0] + c * z[1],
                             LC._wrap(xi[2] + z[2])]))  # fmt: skip
    x0 = np.array(odo)
    w_odo = LC._whiten(0.02, 0.3)
    edges = [(i, i + 1, LC._relative(x0[i], x0[i + 1]), w_odo) for i in range(len(x0) - 1)]
    end = len(x0) - 1
    edges.append((0, end, LC._relative(true_x[0], true_x[end]), LC._whiten(0.05, 0.5)))
    x = LC._solve(x0, edges, iterations=10)
    before = np.linalg.norm(x0[:, :2] - true_x[:, :2], axis=1)
    after = np.linalg.norm(x[:, :2] - true_x[:, :2], axis=1)
    assert before.max() > 1.0  # the bias leaves the square open by metres
    assert after.max() < 0.25 * before.max()
    assert np.linalg.norm(x[end, :2] - x[0, :2] - (true_x[end, :2] - true_x[0, :2])) < 0.05
    np.testing.assert_allclose(x[0], x0[0], atol=1e-6)  # the first node stays


def _world(rng: np.random.Generator) -> np.ndarray:
    """Walls and posts around a 20 m × 20 m loop, as a dense point set."""
    pts = []
    for x0, y0, x1, y1 in [(-8, -8, 28, -8), (28, -8, 28, 28), (28, 28, -8, 28), (-8, 28, -8, -8),
                           (4, 4, 16, 4), (16, 4, 16, 16), (4, 16, 9, 16)]:  # fmt: skip
        n = int(np.hypot(x1 - x0, y1 - y0) / 0.1)
        t = np.linspace(0, 1, n)
        for z in np.arange(-0.5, 2.0, 0.2):
            pts.append(np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), np.full(n, z)], 1))
    for _ in range(30):
        cx, cy = rng.uniform(-6, 26, 2)
        a = np.linspace(0, 2 * np.pi, 40)
        for z in np.arange(-0.5, 2.0, 0.2):
            pts.append(np.stack([cx + 0.2 * np.cos(a), cy + 0.2 * np.sin(a), np.full(40, z)], 1))
    ground = rng.uniform([-8, -8], [28, 28], (20000, 2))
    pts.append(np.column_stack([ground, np.full(len(ground), -0.6)]))
    return np.concatenate(pts)


def _drifted_loop(yaw_bias_deg: float) -> tuple[LC.Keyframes, np.ndarray]:
    rng = np.random.default_rng(1)
    world = _world(rng)
    cfg = dataclasses.replace(LC.LoopConfig(enabled=True), keyframe_dist_m=1.9)
    kf = LC.Keyframes(cfg)
    # true path: around the inner block, 2 m per keyframe, 4 s apart (two laps)
    corners = np.array([[0, 0], [20, 0], [20, 20], [0, 20], [0, 0]], dtype=float)
    path = []
    for _lap in range(2):
        for a, b in itertools.pairwise(corners):
            for t in np.arange(0, 1, 0.1):
                path.append(a + t * (b - a))
    path = np.array(path)
    heading = np.arctan2(*(np.roll(path, -1, 0) - path)[:, ::-1].T)
    truth = []
    est = np.zeros(3)
    prev = None
    for k, (p, h) in enumerate(zip(path, heading, strict=True)):
        true_x = np.array([p[0], p[1], h])
        if prev is not None:  # odometry: the true increment, with a heading bias
            z = LC._relative(prev, true_x)
            z[2] += np.radians(yaw_bias_deg)
            c, s = np.cos(est[2]), np.sin(est[2])
            est = np.array([est[0] + c * z[0] - s * z[1], est[1] + s * z[0] + c * z[1],
                            est[2] + z[2]])  # fmt: skip
        else:
            est = true_x.copy()
        prev = true_x
        t_true = _pose(*true_x)
        local = (world - t_true[:3, 3]) @ t_true[:3, :3]
        local = local[np.linalg.norm(local[:, :2], axis=1) < 20]
        kf.offer(k, k * 4 * 10**9, _pose(*est), local)
        truth.append(true_x)
    return kf, np.array(truth)


@pytest.fixture(scope="module")
def drifted() -> tuple[LC.Keyframes, np.ndarray]:
    return _drifted_loop(0.4)


def test_a_drifted_second_lap_is_pulled_back_onto_the_first(
    drifted: tuple[LC.Keyframes, np.ndarray],
) -> None:
    kf, truth = drifted
    corr, rep = LC.close_loops(kf)
    x0 = np.array([LC._se2(p) for p in kf.pose])
    c, s = np.cos(corr[:, 2]), np.sin(corr[:, 2])
    xy = np.stack([c * x0[:, 0] - s * x0[:, 1] + corr[:, 0],
                   s * x0[:, 0] + c * x0[:, 1] + corr[:, 1]], 1)  # fmt: skip
    before = np.linalg.norm(x0[:, :2] - truth[:, :2], axis=1)
    after = np.linalg.norm(xy - truth[:, :2], axis=1)
    assert rep["keyframes"] == len(truth) and rep["accepted"] >= 10
    assert before.max() > 2.0
    assert after.max() < min(0.5, 0.2 * before.max()), (before.max(), after.max(), rep)


def test_loop_closure_is_deterministic(drifted: tuple[LC.Keyframes, np.ndarray]) -> None:
    kf, _ = drifted
    a, ra = LC.close_loops(kf)
    b, rb = LC.close_loops(kf)
    assert a.tobytes() == b.tobytes() and ra == rb


def test_a_candidate_metres_from_its_guess_is_refused(
    drifted: tuple[LC.Keyframes, np.ndarray],
) -> None:
    """Keyframe 5 lies 10 m along the wall from keyframe 0; its pose is set to keyframe
    0's, so the check starts from a guess 10 m off: refused (too far, or no fit)."""
    kf, _ = drifted
    wrong = dataclasses.replace(kf, pose=list(kf.pose))
    wrong.pose[5] = kf.pose[0]
    assert LC._check_loop(wrong, 0, 5, threads=1) is None
    assert LC._check_loop(kf, 0, 40, threads=1) is not None  # the true revisit passes


def test_short_drives_have_no_candidates() -> None:
    kf = LC.Keyframes(LC.LoopConfig(enabled=True))
    for k in range(5):
        kf.offer(k, k * 10**9, _pose(2.0 * k, 0.0, 0.0), np.zeros((0, 3)))
    corr, rep = LC.close_loops(kf)
    assert rep["candidates"] == 0 and not corr.any()
