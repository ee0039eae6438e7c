"""What the encoder sees: per-point obstacle flags, the obstacle-first point cap, pillar
nodes over the planning region, augmentation, and the densified collision loss."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest
import torch

from drift import losses as L
from drift import metrics as M
from drift.data import DataConfig, ShardDataset, augment_row, priority_indices, scene_arrays
from drift.models.ssp import SSPConfig, SSPEncoder, pillar_nodes

if TYPE_CHECKING:
    from pathlib import Path


def _cloud(rng: np.random.Generator) -> np.ndarray:
    ground = np.concatenate([rng.uniform(-20, 20, (3000, 2)), np.zeros((3000, 1))], axis=1)
    # a post 10 m ahead and a wall 14 m to the left, 0.2-1.2 m above the ground
    th = rng.uniform(0, 2 * np.pi, 200)
    post = np.stack([10 + 0.2 * np.cos(th), 0.2 * np.sin(th), rng.uniform(0.2, 1.2, 200)], 1)
    wall = np.stack([rng.uniform(-5, 5, 300), np.full(300, 14.0), rng.uniform(0.2, 1.2, 300)], 1)
    return np.concatenate([ground, post, wall]).astype(np.float32)


def test_scene_arrays_flag_obstacles_as_the_metrics_do_and_keep_them_under_the_cap() -> None:
    xyz = _cloud(np.random.default_rng(0))
    cfg = DataConfig(max_points=800, max_obstacles=None, obstacle_share=0.5)
    out = scene_arrays(xyz, np.zeros(len(xyz), np.uint8), "s", cfg)
    band = M.obstacle_band(xyz, M.MetricsConfig())
    # the metric's obstacle set, untouched (no cap): the same points
    assert len(out["obstacles"]) == len(band) == 500
    np.testing.assert_array_equal(np.sort(out["obstacles"], axis=0), np.sort(band, axis=0))
    # the cap keeps obstacles first: all 500 would exceed half of 800, so 400 and 400
    assert len(out["points"]) == 800 and int(out["points_obst"].sum()) == 400
    assert np.all(out["points_hag"][out["points_obst"]] >= 0.2)
    # deterministic per sample id
    again = scene_arrays(xyz, np.zeros(len(xyz), np.uint8), "s", cfg)
    np.testing.assert_array_equal(again["points"], out["points"])


def test_priority_cap_fills_from_the_other_part_when_one_runs_short() -> None:
    prio = np.zeros(100, bool)
    prio[:10] = True
    idx = priority_indices(prio, 50, 0.5, "x", 0)
    assert idx is not None and len(idx) == 50 and prio[idx].sum() == 10
    assert priority_indices(prio, 200, 0.5, "x", 0) is None


def _batch(xyz: np.ndarray, cfg: DataConfig) -> dict[str, torch.Tensor]:
    from drift.data import collate

    row = scene_arrays(xyz, np.zeros(len(xyz), np.uint8), "s", cfg)
    row.update(
        sample_id="s",
        vel_hist=np.zeros((10, 2), np.float32),
        goal=np.array([15.0, 0.0], np.float32),
        goal_far=np.array([15.0, 0.0], np.float32),
        traj=np.zeros((16, 2), np.float32),
    )
    return collate([row])


def test_pillar_nodes_reach_the_far_obstacles_the_nearest_voxels_miss() -> None:
    xyz = _cloud(np.random.default_rng(1))
    batch = _batch(xyz, DataConfig(max_points=4096))

    def pillars(cap: int) -> tuple[torch.Tensor, ...]:
        keys = ("points", "points_mask", "points_hag", "points_obst")
        return pillar_nodes(*(batch[k] for k in keys), cap, 0.4, 2.0, 16.0, 0.25)

    cent, _, top, flag, mask = pillars(64)
    xy = cent[0, mask[0], :2].numpy()
    is_obst = flag[0, mask[0]].numpy() > 0.5
    # the post 10 m ahead and the wall 14 m away are both among the nodes
    assert np.min(np.linalg.norm(xy - [10.0, 0.0], axis=1)) < 0.4
    assert np.min(np.abs(xy[is_obst, 1] - 14.0)) < 0.4
    # every obstacle column fits under the cap less the ground reserve (16), so all are
    # kept, and ground columns fill the rest of the cap
    n_obst = int(is_obst.sum())
    assert 26 <= n_obst <= 48 and int((~is_obst).sum()) == 64 - n_obst
    assert np.all(np.linalg.norm(xy, axis=1) <= 16.0 + 1e-4)
    assert np.all(top[0, mask[0]].numpy()[is_obst] >= 0.2)
    # with a cap below the obstacle columns, the ground keeps its reserve
    _, _, _, flag2, mask2 = pillars(20)
    kept = flag2[0, mask2[0]].numpy() > 0.5
    assert int(mask2.sum()) == 20 and int(kept.sum()) == 15 and int((~kept).sum()) == 5
    # nearest voxels (the paper's cap) keep only ground near the robot
    enc = SSPEncoder(SSPConfig(selection="nearest", obstacle_first=False, max_nodes=64))
    near, _, nmask = enc.nodes(batch)
    assert float(torch.linalg.vector_norm(near[0, nmask[0], :2], dim=1).max()) < 5.0


def test_pillars_are_batched_per_sample() -> None:
    rng = np.random.default_rng(2)
    from drift.data import collate

    rows = []
    for shift in (0.0, 5.0):
        xyz = _cloud(rng)
        xyz[:, 1] += shift
        r = scene_arrays(xyz, np.zeros(len(xyz), np.uint8), "s", DataConfig())
        r.update(
            sample_id="s",
            vel_hist=np.zeros((10, 2), np.float32),
            goal=np.zeros(2, np.float32),
            goal_far=np.zeros(2, np.float32),
            traj=np.zeros((16, 2), np.float32),
        )
        rows.append(r)
    both = collate(rows)
    enc = SSPEncoder(SSPConfig(max_nodes=48))
    cent_b, feat_b, mask_b = enc.nodes(both)
    for i in range(2):
        one = collate([rows[i]])
        cent, feat, mask = enc.nodes(one)
        n = int(mask.sum())
        assert int(mask_b[i].sum()) == n
        torch.testing.assert_close(cent_b[i, :n], cent[0, :n])
        torch.testing.assert_close(feat_b[i, :n], feat[0, :n])


def test_augmentation_moves_the_scene_and_its_label_together(tiny_dataset: Path) -> None:
    ds = ShardDataset(tiny_dataset, "train", DataConfig(max_obstacles=None))
    row = ds[0]
    rng = np.random.default_rng(0)
    cfg = DataConfig(augment=True, augment_yaw_deg=180.0, augment_mirror=True)
    mcfg = M.MetricsConfig()
    seen_mirror = False
    for _ in range(8):
        aug = augment_row(row, rng, cfg)
        # a rigid map of the plane: distances to the origin and between points are kept
        np.testing.assert_allclose(
            np.linalg.norm(aug["traj"], axis=1), np.linalg.norm(row["traj"], axis=1), rtol=1e-5
        )
        np.testing.assert_allclose(aug["points"][:, 2], row["points"][:, 2])
        # the label's collision status against its own (moved) obstacles is unchanged
        for key in ("traj",):
            a = M.collisions(aug[key][None], [aug["obstacles"]], mcfg.collision_radius)
            b = M.collisions(row[key][None], [row["obstacles"]], mcfg.collision_radius)
            assert bool(a[0]) == bool(b[0])
        np.testing.assert_allclose(aug["goal"], aug["traj"][-1], atol=1e-5)
        if aug["vel_hist"][0, 1] != row["vel_hist"][0, 1]:
            seen_mirror = True
            np.testing.assert_allclose(aug["vel_hist"][:, 1], -row["vel_hist"][:, 1])
    assert seen_mirror
    # training rows only
    train = ShardDataset(tiny_dataset, "train", cfg, part="train")
    val = ShardDataset(tiny_dataset, "train", cfg, part="val")
    assert train.augment and not val.augment


def test_densified_collision_loss_sees_a_post_between_two_waypoints() -> None:
    # two waypoints 1 m apart straddle a post: the paper's waypoint form is blind to it
    traj = torch.tensor([[[float(x), 0.0] for x in range(1, 17)]], requires_grad=True)
    post = torch.tensor([[[4.5, 0.05, 0.5]]])
    mask = torch.ones(1, 1, dtype=torch.bool)
    assert float(L.l_coll(traj, post, mask, r_safe=0.4).detach()) == 0.0
    dense = L.l_coll(traj, post, mask, r_safe=0.4, step_m=0.1)
    assert float(dense.detach()) > 0.0
    dense.backward()
    assert traj.grad is not None
    # it pushes the two waypoints beside the post away from it (y < 0 side)
    assert float(traj.grad[0, 3, 1]) > 0 and float(traj.grad[0, 4, 1]) > 0
    # a clear path costs nothing
    far = torch.tensor([[[4.5, 5.0, 0.5]]])
    assert float(L.l_coll(traj, far, mask, r_safe=0.4, step_m=0.1).detach()) == 0.0


@pytest.mark.parametrize("w", [None, torch.tensor([1.0, 0.0])])
def test_aux_losses_take_per_sample_weights(w: torch.Tensor | None) -> None:
    pred = torch.randn(2, 16, 2)
    gt = torch.randn(2, 16, 2)
    goal = gt[:, -1]
    full = L.l_imit(pred, gt, goal, 0.1, w)
    first = L.l_imit(pred[:1], gt[:1], goal[:1], 0.1)
    if w is None:
        second = L.l_imit(pred[1:], gt[1:], goal[1:], 0.1)
        torch.testing.assert_close(full, (first + second) / 2)
    else:
        torch.testing.assert_close(full, first / 2)
