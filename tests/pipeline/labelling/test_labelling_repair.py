"""Labels are checked against their own sample cloud and re-planned around what it shows."""

from __future__ import annotations

from collections import Counter

import numpy as np
from label_world import corridor_map

from pipeline.geometry.obstacles import Clearance
from pipeline.labelling.config import LabelConfig
from pipeline.labelling.planner import Labels, MapContext, to_local
from pipeline.labelling.repair import hits, hits_many, repair_labels

CHECK = Clearance()
CFG = LabelConfig()


def _post(x: float, y: float, r: float = 0.3, n: int = 40) -> np.ndarray:
    """Points on a post's surface (local xy), as one LiDAR ring would see it."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1).astype(np.float32)


def _straight_label(pose: np.ndarray, goal_xy: np.ndarray) -> Labels:
    g = to_local(pose, goal_xy)
    s = np.linspace(0, 1, 17)[1:, None]
    traj = (g[None, :] * s)[None]
    return Labels(
        anchor=np.array([0]),
        goal_slot=np.array([0]),
        goal_xy=goal_xy[None],
        traj=traj,
        astar_length_m=np.array([float(np.linalg.norm(g))]),
    )


def test_label_through_an_unmapped_post_is_replanned_around_it() -> None:
    # the map has a free lane at y = 4.5 (between the pillars and the wall) from x = 20 to 30
    ctx = MapContext.build(corridor_map(), CFG)
    pose = np.array([20.0, 4.5, 0.0])
    goal = np.array([30.0, 4.5])
    labels = _straight_label(pose, goal)
    post = _post(5.0, 0.0)  # the sample's cloud: a post 5 m ahead, on the label
    assert hits(labels.traj[0], post, CHECK)
    out, counts = repair_labels(
        ctx, labels, pose[None], [post], np.array([True]), None, CFG, CHECK, (1.0, 0.5)
    )
    assert counts == Counter(checked=1, replanned=1)
    assert len(out.anchor) == 1
    new = out.traj[0]
    assert not hits(new, post, CHECK)
    # the new label still leads to the same goal and goes around the post, not back
    assert np.linalg.norm(new[-1] - to_local(pose, goal)) < 0.2
    assert np.abs(new[:, 1]).max() > 0.5
    assert out.astar_length_m[0] > labels.astar_length_m[0]


def test_clear_labels_are_kept_unchanged() -> None:
    ctx = MapContext.build(corridor_map(), CFG)
    pose = np.array([20.0, 4.5, 0.0])
    labels = _straight_label(pose, np.array([30.0, 4.5]))
    side = _post(5.0, 1.2)  # 0.9 m beside the label: clear by the 0.3 m test
    out, counts = repair_labels(
        ctx, labels, pose[None], [side], np.array([True]), None, CFG, CHECK, (1.0, 0.5)
    )
    assert counts == Counter(checked=1)
    np.testing.assert_array_equal(out.traj, labels.traj)


def test_label_is_dropped_when_the_cloud_blocks_every_way() -> None:
    ctx = MapContext.build(corridor_map(), CFG)
    pose = np.array([20.0, 4.5, 0.0])
    labels = _straight_label(pose, np.array([30.0, 4.5]))
    # a wall across the whole corridor, 4 m ahead
    ys = np.arange(-7.0, 7.0, 0.05)
    wall = np.stack([np.full_like(ys, 4.0), ys - 4.5], axis=1).astype(np.float32)
    out, counts = repair_labels(
        ctx, labels, pose[None], [wall], np.array([True]), None, CFG, CHECK, (1.0, 0.5)
    )
    assert counts == Counter(checked=1, label_hits_own_cloud=1)
    assert len(out.anchor) == 0


def test_batched_check_equals_one_by_one() -> None:
    rng = np.random.default_rng(2)
    obst = rng.uniform(-20, 20, (400, 2)).astype(np.float32)
    trajs = np.cumsum(rng.normal(0.4, 0.3, (40, 16, 2)), axis=1)
    got = hits_many(trajs, obst, CHECK)
    want = np.array([hits(t, obst, CHECK) for t in trajs])
    np.testing.assert_array_equal(got, want)
    assert got.any() and not got.all()
    assert not hits_many(trajs, np.zeros((0, 2), np.float32), CHECK).any()
