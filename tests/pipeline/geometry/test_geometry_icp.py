from __future__ import annotations

import numpy as np
import pytest
from scene_factory import Box, lidar_extrinsic, planar_pose, ray_cast, structured_scene

from pipeline.geometry.register import RegisterConfig
from pipeline.geometry.registration import LocalMapIcp, VoxelMap, voxel_keys
from pipeline.geometry.transforms import rotation_angle, se3_inverse


def _err(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    d = se3_inverse(a) @ b
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(rotation_angle(d[:3, :3])))


@pytest.mark.parametrize("fuse", [False, True])
def test_icp_recovers_known_perturbation_on_structured_scene(fuse: bool) -> None:
    boxes = structured_scene()
    ext = lidar_extrinsic()
    icp = LocalMapIcp(RegisterConfig(fuse_odometry=fuse).icp_config())
    t0 = planar_pose(-6.0, 0.0, 0.0) @ ext
    first = icp.register(icp.prepare(ray_cast(t0, boxes, n_azimuth=900)), t0)
    assert not first.accepted  # nothing to match against yet: the guess is kept
    np.testing.assert_array_equal(first.pose, t0)

    t1 = planar_pose(-5.0, 0.3, 0.05) @ ext
    perturbed = planar_pose(0.25, -0.15, np.radians(3.0)) @ t1
    res = icp.register(icp.prepare(ray_cast(t1, boxes, n_azimuth=900, noise_m=0.01)), perturbed)
    before, after = _err(t1, perturbed), _err(t1, res.pose)
    assert res.accepted and res.fitness > 0.8
    # the odometry prior of the fusion holds back part of a correction this large
    assert after[0] < (0.1 if fuse else 0.05) and after[0] < before[0] / 3
    assert after[1] < 0.5 < before[1]


def test_icp_rejects_implausible_correction_and_keeps_guess() -> None:
    boxes = structured_scene()
    ext = lidar_extrinsic()
    cfg = RegisterConfig(max_correction_m=0.05).icp_config()
    icp = LocalMapIcp(cfg)
    t0 = planar_pose(-6.0, 0.0, 0.0) @ ext
    icp.register(icp.prepare(ray_cast(t0, boxes, n_azimuth=720)), t0)
    t1 = planar_pose(-5.5, 0.0, 0.0) @ ext
    guess = planar_pose(0.3, 0.0, 0.0) @ t1
    res = icp.register(icp.prepare(ray_cast(t1, boxes, n_azimuth=720)), guess)
    assert not res.accepted and np.isfinite(res.fitness)
    np.testing.assert_array_equal(res.pose, guess)


def test_rejected_scan_is_not_added_and_the_window_restarts_after_a_run_of_them() -> None:
    boxes = structured_scene()
    ext = lidar_extrinsic()
    icp = LocalMapIcp(RegisterConfig(max_correction_m=0.05).icp_config())
    t0 = planar_pose(-6.0, 0.0, 0.0) @ ext
    icp.register(icp.prepare(ray_cast(t0, boxes, n_azimuth=720)), t0)
    assert len(icp._frames) == 1
    t1 = planar_pose(-4.5, 0.0, 0.0) @ ext  # past keyframe_dist_m: a keyframe if accepted
    far_off = planar_pose(0.3, 0.0, 0.0) @ t1
    scan1 = icp.prepare(ray_cast(t1, boxes, n_azimuth=720))
    target, first = icp._target, icp._frames[0]
    for i in range(icp.RESTART_AFTER_REJECTED - 1):
        res = icp.register(scan1, far_off)
        assert not res.accepted
        # the misplaced scan stays out: the window and its target are unchanged
        assert len(icp._frames) == 1 and icp._frames[0] is first and icp._target is target, i
    res = icp.register(scan1, far_off)
    assert not res.accepted and icp.restarts == 1
    # the window now holds only this scan, at its guessed pose
    assert len(icp._frames) == 1 and icp._target is not target
    np.testing.assert_allclose(icp._last_key, far_off)
    # an accepted scan is added as before (it moved past keyframe_dist_m again)
    t2 = planar_pose(-3.0, 0.0, 0.0) @ ext
    guess2 = planar_pose(0.3, 0.0, 0.0) @ t2  # consistent with the restarted window's offset
    res = icp.register(icp.prepare(ray_cast(t2, boxes, n_azimuth=720)), guess2)
    assert res.accepted and len(icp._frames) == 2


def test_voxel_map_keeps_one_point_per_voxel_and_stays_bounded() -> None:
    rng = np.random.default_rng(0)
    vm = VoxelMap(0.5, merge_fraction=0.1)
    block = rng.uniform(0, 5, size=(20_000, 3)).astype(np.float32)  # 10^3 voxels
    for _ in range(5):  # revisiting the same area does not grow the map
        vm.add(block + rng.normal(0, 0.01, block.shape).astype(np.float32))
    pts = vm.points()
    assert len(vm) == pts.shape[0]
    assert 1000 <= len(vm) <= 11**3
    assert np.unique(voxel_keys(pts, 0.5)).shape[0] == pts.shape[0]


def test_icp_source_subsample_keeps_structure_first() -> None:
    cfg = RegisterConfig(max_source_points=1000, ground_share=0.3).icp_config()
    icp = LocalMapIcp(cfg)
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-20, 20, (9000, 2)), np.full(9000, -0.7)])
    structure = np.column_stack([rng.uniform(-20, 20, (2000, 2)), rng.uniform(0.0, 1.0, 2000)])
    pts = np.concatenate([ground, structure])
    keep = icp._subsample(pts)
    assert keep.shape[0] == 1000 and np.unique(keep).shape[0] == 1000
    assert int((pts[keep, 2] < cfg.ground_below_m).sum()) == 300
    # little structure: the ground fills the budget
    few = np.concatenate([ground, structure[:100]])
    keep = icp._subsample(few)
    assert keep.shape[0] == 1000 and int((few[keep, 2] >= cfg.ground_below_m).sum()) == 100


def _corridor_step(fuse: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    walls = [Box((-100, 3.0, 0), (100, 3.3, 2.5)), Box((-100, -3.3, 0), (100, -3.0, 2.5))]
    ext = lidar_extrinsic()
    icp = LocalMapIcp(RegisterConfig(fuse_odometry=fuse).icp_config())
    t0 = planar_pose(0.0, 0.0, 0.0) @ ext
    icp.register(icp.prepare(ray_cast(t0, walls, n_azimuth=720)), t0)
    t1 = planar_pose(0.5, 0.0, 0.0) @ ext
    guess = t1.copy()
    guess[:2, 3] += [0.2, 0.15]  # off along the corridor (unobservable) and across it
    res = icp.register(icp.prepare(ray_cast(t1, walls, n_azimuth=720, noise_m=0.01)), guess)
    assert res.accepted
    return res.pose, guess, t1


def test_fusion_keeps_odometry_where_the_scene_is_degenerate() -> None:
    pose, guess, truth = _corridor_step(fuse=True)
    assert abs(pose[1, 3] - truth[1, 3]) < 0.03  # across the corridor: corrected
    assert abs(pose[0, 3] - guess[0, 3]) < 0.1  # along it: the odometry guess stands
    plain, _, _ = _corridor_step(fuse=False)
    # plain ICP slides along the corridor; the fused estimate stays closer to the truth
    assert abs(pose[0, 3] - truth[0, 3]) < abs(plain[0, 3] - truth[0, 3])
