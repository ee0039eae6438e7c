from __future__ import annotations

import functools

import numpy as np
import pytest
import yaml
from scene_factory import (
    Box,
    lidar_extrinsic,
    occupancy_from_scans,
    planar_pose,
    ray_cast,
    truth_layout,
)

from pipeline.geometry.transforms import transform_points
from pipeline.grids.evaluate import precision_recall
from pipeline.grids.export import read_pgm, write_map_server
from pipeline.grids.mapping import MapConfig, crop_to_known
from pipeline.grids.occupancy import inflate
from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN, OccupancyMap

WALL = Box((6.0, -4.0, 0.0), (6.3, 4.0, 2.0))
POST = Box((3.0, 2.0, 0.0), (3.3, 2.3, 1.5))
POSES = [(0.0, 0.0, 0.0), (0.5, -0.3, 0.1), (1.0, 0.2, -0.1), (-0.5, 0.0, 0.2)]


def _build(
    boxes: list[Box], slope: tuple[float, float] = (0.0, 0.0), cfg: MapConfig | None = None
) -> OccupancyMap:
    cfg = cfg or MapConfig(max_range_m=15.0)
    ext = lidar_extrinsic()
    scans = []
    for x, y, yaw in POSES:
        z = slope[0] * x + slope[1] * y
        t = planar_pose(x, y, yaw, z=z) @ ext
        pts = ray_cast(
            t, boxes, n_azimuth=900, max_range=cfg.max_range_m, ground_slope=slope, noise_m=0.01
        )
        scans.append((t[:3, 3], transform_points(t, pts)))
    m, _ = occupancy_from_scans(cfg, scans, np.array([p[:2] for p in POSES]))
    return m


@functools.cache
def _scene_map() -> OccupancyMap:
    return _build([WALL, POST])


def _at(m: OccupancyMap, x: float, y: float) -> int:
    iy, ix = m.world_to_cell(np.array([x, y]))
    return int(m.grid[iy, ix])


def test_known_obstacles_are_occupied_beams_free_and_shadow_unknown() -> None:
    m = _scene_map()
    for y in (-2.0, -0.55, 0.05, 1.25, 3.0):  # the wall's face cells
        assert _at(m, 6.05, y) == OCCUPIED
    assert _at(m, 3.05, 2.05) == OCCUPIED  # the post's front corner
    for x, y in ((2.0, 0.0), (4.5, -1.0), (5.75, 0.0), (-3.0, 0.5), (3.1, 1.5)):
        assert _at(m, x, y) == FREE, (x, y)
    for x, y in ((7.5, 0.0), (9.0, 2.0), (6.5, -1.0)):  # behind the wall
        assert _at(m, x, y) == UNKNOWN, (x, y)
    assert _at(m, 3.9, 2.9) == UNKNOWN  # in the post's shadow
    # the open space: nothing spurious (only wall and post cells are occupied)
    occ = m.cell_to_world(np.argwhere(m.grid == OCCUPIED))
    near_wall = (occ[:, 0] >= 5.9) & (occ[:, 0] <= 6.4) & (np.abs(occ[:, 1]) <= 4.1)
    near_post = (occ[:, 0] >= 2.9) & (occ[:, 0] <= 3.4) & (occ[:, 1] >= 1.9) & (occ[:, 1] <= 2.4)
    assert (near_wall | near_post).all()


def test_gently_sloped_ground_makes_no_obstacles() -> None:
    m = _build([POST], slope=(0.06, -0.03))
    occ = m.cell_to_world(np.argwhere(m.grid == OCCUPIED))
    assert occ.shape[0] > 0
    assert (np.abs(occ - [3.15, 2.15]).max(axis=1) <= 0.3).all()
    assert (m.grid == FREE).sum() > 10_000


def test_precision_recall_against_true_layout() -> None:
    m = _scene_map()
    truth = truth_layout([WALL, POST], (-20.0, -20.0), (400, 400), 0.1)
    pr = precision_recall(m, truth == OCCUPIED, np.array([-20.0, -20.0]), 0.1)
    assert pr["precision"] > 0.95 and pr["recall"] > 0.9
    # a layout without the post: the post's cells become false positives
    truth_wo = truth_layout([WALL], (-20.0, -20.0), (400, 400), 0.1)
    worse = precision_recall(m, truth_wo == OCCUPIED, np.array([-20.0, -20.0]), 0.1)
    assert worse["precision"] < pr["precision"]


def test_inflation_radius_and_clearance_cost() -> None:
    grid = np.zeros((41, 41), dtype=np.uint8)
    grid[20, 20] = OCCUPIED
    grid[0, :] = UNKNOWN
    lethal, cost = inflate(grid, 0.1, 0.4, 2.0, 0.5, unknown_is_lethal=True)
    iy, ix = np.mgrid[0:41, 0:41]
    d = np.hypot(iy - 20, ix - 20) * 0.1
    np.testing.assert_array_equal(lethal[1:], (d <= 0.4 + 1e-9)[1:])
    assert lethal[0].all()  # unknown is lethal
    assert np.isinf(cost[lethal]).all()
    assert cost[20, 25] == pytest.approx(2.0 * np.exp(-(0.5 - 0.4) / 0.5), rel=1e-5)
    assert cost[20, 25] > cost[20, 30] > cost[20, 40] > 0
    lethal2, _ = inflate(grid, 0.1, 0.4, 2.0, 0.5, unknown_is_lethal=False)
    assert not lethal2[0].any()


def test_map_server_pgm_and_yaml_are_consistent_with_the_grid(tmp_path) -> None:  # type: ignore[no-untyped-def]
    m = _scene_map()
    write_map_server(m, tmp_path / "occupancy.pgm", tmp_path / "occupancy.yaml")
    meta = yaml.safe_load((tmp_path / "occupancy.yaml").read_text())
    assert meta["image"] == "occupancy.pgm" and meta["negate"] == 0
    assert meta["resolution"] == pytest.approx(0.1)
    assert meta["origin"] == pytest.approx([m.origin[0], m.origin[1], 0.0])
    assert (meta["occupied_thresh"], meta["free_thresh"]) == (0.65, 0.196)
    img = read_pgm(tmp_path / "occupancy.pgm")
    assert img.shape == m.shape
    # map_server: occupancy = (255 - pixel) / 255, top row = max y
    occ = (255 - img[::-1].astype(float)) / 255.0
    np.testing.assert_array_equal(occ > meta["occupied_thresh"], m.grid == OCCUPIED)
    np.testing.assert_array_equal(occ < meta["free_thresh"], m.grid == FREE)
    # a world point: its pgm pixel from the yaml alone matches the npz cell
    x, y = 6.05, 0.05
    col = int((x - meta["origin"][0]) / meta["resolution"])
    row = img.shape[0] - 1 - int((y - meta["origin"][1]) / meta["resolution"])
    assert img[row, col] == 0 and _at(m, x, y) == OCCUPIED


def test_crop_to_known_keeps_world_coordinates() -> None:
    m = _scene_map()
    grid, origin = crop_to_known(m.grid, m.origin, m.resolution, 1.0)
    assert grid.shape[0] < m.shape[0] or grid.shape[1] < m.shape[1]
    assert (grid != UNKNOWN).sum() == (m.grid != UNKNOWN).sum()
    c = OccupancyMap(grid, grid == OCCUPIED, grid.astype(np.float32), origin, m.resolution, 0.4)
    for x, y in ((6.05, 0.05), (3.05, 2.05), (2.0, 0.0)):
        assert _at(c, x, y) == _at(m, x, y)
