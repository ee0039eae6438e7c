from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ValidationError
from pipeline.sim.config import SimConfig, world_stem
from pipeline.sim.world import FEATURE_CLASSES, World, generate_world

CFG = SimConfig()


@pytest.fixture(scope="module")
def world() -> World:
    return generate_world(CFG, 0)


def _free_span(world: World, center: tuple[float, float], axis: tuple[float, float]) -> float:
    """Free width across ``axis`` at ``center``, ray-marched in the band-occupancy grid."""
    blocked = world.blocked(CFG.band_low_m, CFG.band_high_m)
    normal = np.array([-axis[1], axis[0]])
    s = np.arange(0.0, 5.0, 0.02)
    total = 0.0
    for sign in (1.0, -1.0):
        pts = np.asarray(center) + sign * s[:, None] * normal
        iy, ix = world.cells(pts)
        hit = blocked[iy, ix]
        total += float(s[np.argmax(hit)]) if hit.any() else 5.0
    return total


def test_same_seed_same_world_and_different_seeds_differ(world: World) -> None:
    again = generate_world(CFG, 0)
    for name in ("ground", "lo", "hi", "material"):
        np.testing.assert_array_equal(getattr(world, name), getattr(again, name))
    other = generate_world(SimConfig(seed=8), 0)
    assert not np.array_equal(world.hi, other.hi)
    assert not np.array_equal(world.ground, other.ground)
    # the second world of a dataset is a different world too
    assert not np.array_equal(world.hi, generate_world(CFG, 1).hi)


def test_world_has_every_feature_class(world: World) -> None:
    assert set(FEATURE_CLASSES) <= set(world.tiles)
    assert world.tiles[0] == "open"  # the drive starts in an open field
    for kind in ("trees", "bushes", "rocks", "walls", "buildings"):
        assert world.counts.get(kind, 0) > 0, kind
    # canopies overhang: some cells hold an obstacle that starts well above the ground
    assert np.any((world.hi > 0) & (world.lo > CFG.band_high_m))


def test_narrow_passages_and_doorways_are_narrower_than_2m_but_passable(world: World) -> None:
    kinds = {p.kind for p in world.passages}
    assert kinds == {"corridor", "doorway"}
    for p in world.passages:
        span = _free_span(world, p.center, p.axis)
        assert span < 2.0, p
        assert span > 2 * CFG.robot_radius_m + 0.2, p
    # a lintel spans each doorway: blocked for rays above 2.1 m, free in the robot's band
    blocked = world.blocked(CFG.band_low_m, CFG.band_high_m)
    for p in world.passages:
        iy, ix = world.cells(np.asarray(p.center))
        assert not blocked[iy, ix]
        if p.kind == "doorway":
            assert world.lo[iy, ix] == pytest.approx(CFG.lintel_m)


def test_clutter_is_dense_along_its_lane_and_open_fields_are_open(world: World) -> None:
    blocked = world.blocked(CFG.band_low_m, CFG.band_high_m)
    res = world.resolution
    yy, xx = np.mgrid[-30:31, -30:31] * res
    disc = np.hypot(xx, yy) <= 3.0
    fractions = []
    for lane in world.clutter_lanes:
        for c in lane[1:-1]:
            iy, ix = world.cells(np.asarray(c))
            patch = blocked[iy - 30 : iy + 31, ix - 30 : ix + 31]
            fractions.append(float(patch[disc].mean()))
    assert max(fractions) > 0.15
    x0, x1, y0, y1 = world.open_fields[0]
    iy0, ix0 = world.cells(np.array([x0, y0]))
    iy1, ix1 = world.cells(np.array([x1, y1]))
    assert blocked[iy0:iy1, ix0:ix1].mean() < 0.02


def test_ground_is_gently_uneven(world: World) -> None:
    g = world.ground
    assert 0.1 < float(g.max() - g.min()) < 2 * CFG.ground_amplitude_m + 1e-6
    slope = np.hypot(*np.gradient(g.astype(np.float64), world.resolution))
    assert float(slope.max()) < 0.15


def test_config_rejects_unknown_format_and_stem() -> None:
    with pytest.raises(ValidationError, match="unknown format"):
        SimConfig(formats=("bag", "zip"))
    with pytest.raises(ValidationError, match="duration_s"):
        SimConfig(duration_s=0)
    with pytest.raises(ValidationError, match="worlds"):
        SimConfig(worlds=0)
    assert SimConfig(formats="mcap, bag,mcap").formats == ("bag", "mcap")  # type: ignore[arg-type]
    assert world_stem(3) == "world_003"
