from __future__ import annotations

import numpy as np
from scene_factory import lidar_extrinsic, planar_pose, ray_cast, structured_scene

from pipeline.geometry.register import RegisterConfig
from pipeline.geometry.registration import LocalMapIcp, VoxelMap, voxel_keys
from pipeline.geometry.transforms import rotation_angle, se3_inverse


def _err(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    d = se3_inverse(a) @ b
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(rotation_angle(d[:3, :3])))


def test_icp_recovers_known_perturbation_on_structured_scene() -> None:
    boxes = structured_scene()
    ext = lidar_extrinsic()
    icp = LocalMapIcp(RegisterConfig().icp_config())
    t0 = planar_pose(-6.0, 0.0, 0.0) @ ext
    first = icp.register(icp.prepare(ray_cast(t0, boxes, n_azimuth=900)), t0)
    assert not first.accepted  # nothing to match against yet: the guess is kept
    np.testing.assert_array_equal(first.pose, t0)

    t1 = planar_pose(-5.0, 0.3, 0.05) @ ext
    perturbed = planar_pose(0.25, -0.15, np.radians(3.0)) @ t1
    res = icp.register(icp.prepare(ray_cast(t1, boxes, n_azimuth=900, noise_m=0.01)), perturbed)
    before, after = _err(t1, perturbed), _err(t1, res.pose)
    assert res.accepted and res.fitness > 0.8
    assert after[0] < 0.05 < before[0]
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
