"""Beams that pass over a low obstacle must not clear it (map.beam_pass_height_m)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
from scene_factory import Box, lidar_extrinsic, occupancy_from_scans, planar_pose, ray_cast

from pipeline.geometry.transforms import transform_points
from pipeline.grids.evaluate import precision_recall
from pipeline.grids.mapping import MapConfig
from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap

if TYPE_CHECKING:
    from pipeline.grids.occupancy import OccupancyEvidence

# 0.25 m tall, 8.15-8.45 m ahead: from these poses the -5 deg ring meets the ground
# just short of it and the -3 deg ring runs over its top (0.26-0.28 m there), so no
# beam of the 16 hits it, and beams beyond it land on the ground at ~13 m
ROCK = Box((8.15, -0.3, 0.0), (8.45, 0.3, 0.25))
POSES = [(0.0, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, -0.1, 0.0)]
BASE = MapConfig(max_range_m=15.0, min_hits=1, beam_pass_height_m=None)


def _build(cfg: MapConfig) -> tuple[OccupancyMap, OccupancyEvidence]:
    ext = lidar_extrinsic()
    scans = []
    for x, y, yaw in POSES:
        t = planar_pose(x, y, yaw) @ ext
        pts = ray_cast(t, [ROCK], n_azimuth=1800, max_range=cfg.max_range_m, noise_m=0.0)
        scans.append((t[:3, 3], transform_points(t, pts)))
    m, ev = occupancy_from_scans(cfg, scans, np.array([p[:2] for p in POSES]))
    return m, ev


def _cell(m: OccupancyMap, x: float, y: float) -> tuple[int, int]:
    iy, ix = m.world_to_cell(np.array([x, y]))
    return int(iy), int(ix)


def _truth(m: OccupancyMap) -> np.ndarray:
    centres = m.cell_to_world(np.argwhere(np.ones(m.shape, bool))).reshape(*m.shape, 2)
    x, y = centres[..., 0], centres[..., 1]
    return (x >= 8.15) & (x <= 8.45) & (np.abs(y) <= 0.3)


def test_two_d_passes_clear_the_rock_that_beams_run_over() -> None:
    m, ev = _build(BASE)
    rock = _cell(m, 8.3, 0.0)
    assert ev.hits[rock] == 0  # no beam hits it: the premise of the scene
    assert ev.passes[rock] == len(POSES)
    assert m.grid[rock] == FREE
    vt = precision_recall(m, _truth(m), m.origin, m.resolution, tol_cells=0)
    assert vt["true_occupied_mapped_free"] > 0.9


def test_height_aware_passes_leave_the_rock_unknown_and_the_ground_free() -> None:
    m, ev = _build(dataclasses.replace(BASE, beam_pass_height_m=0.2))
    rock = _cell(m, 8.3, 0.0)
    assert ev.passes[rock] == 0
    assert m.grid[rock] == UNKNOWN
    vt = precision_recall(m, _truth(m), m.origin, m.resolution, tol_cells=0)
    assert vt["true_occupied_mapped_free"] < 0.1
    # the open ground in front of it and to the side is still cleared by the beams
    # that run low there (the rings' last stretch before their ground return)
    for x, y in ((3.0, 0.0), (5.0, 1.0), (7.5, 0.0), (7.0, -3.0), (10.0, 3.0)):
        assert m.grid[_cell(m, x, y)] == FREE, (x, y)
    assert (m.grid == OCCUPIED).sum() == 0


def test_a_beam_that_hits_an_obstacle_face_clears_nothing_beyond_it() -> None:
    # the same rock 0.6 m tall is hit by the -3 deg ring: the cells behind stay unknown
    tall = Box((8.15, -0.3, 0.0), (8.45, 0.3, 0.6))
    cfg = dataclasses.replace(BASE, beam_pass_height_m=0.2)
    t = planar_pose(0.0, 0.0, 0.0) @ lidar_extrinsic()
    pts = transform_points(t, ray_cast(t, [tall], n_azimuth=1800, max_range=15.0, noise_m=0.0))
    m, ev = occupancy_from_scans(cfg, [(t[:3, 3], pts)], np.zeros((1, 2)))
    assert m.grid[_cell(m, 8.2, 0.0)] == OCCUPIED
    assert ev.passes[_cell(m, 9.5, 0.0)] == 0
