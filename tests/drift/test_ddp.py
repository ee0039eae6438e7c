"""``drift train --nproc 2``: torch DDP on 2 CPU processes (gloo) is the single-process run
split in two (issue 10): the same global batch, the same loss per step within 1e-4, the
same weights on both ranks, and a checkpoint in the usual format written by rank 0."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
import yaml

from drift.models.registry import planner_from_checkpoint
from drift.train import train, train_config

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "ssp": {"hidden": 16, "layers": 2, "max_nodes": 64, "env_dim": 32, "vel_channels": 8},
    "gtgru": {"hidden": 32, "attn_dim": 16, "k_env": 8, "t_dim": 16},
    "diffusion": {"steps": 20},
}


def _losses(run: Path) -> list[float]:
    rows = (run / "dvclive" / "plots" / "metrics" / "train" / "loss.tsv").read_text().split("\n")
    return [float(r.split("\t")[-1]) for r in rows[1:] if r.strip()]


@pytest.mark.parametrize("model", ["drift", "cvae"])
def test_two_processes_follow_the_single_process_loss(
    tiny_dataset: Path, tmp_path: Path, model: str
) -> None:
    section = yaml.safe_load((ROOT / "params.yaml").read_text())["train"]
    cfg = train_config(section, "quick")
    cfg = dataclasses.replace(
        cfg,
        batch_size=8,
        max_steps=3,
        val_every=1000,
        val_samples=8,
        threads=2,
        num_workers=0,
        device="cpu",
        model={**cfg.model, **TINY},
    )
    one = train(tiny_dataset, tmp_path / "one", model, None, cfg)
    two = train(tiny_dataset, tmp_path / "two", model, None, cfg, nproc=2)
    assert one["steps"] == two["steps"] == 3 and two["nproc"] == 2
    assert two["replica_max_abs_diff"] == 0.0  # both ranks hold the same weights
    a, b = _losses(tmp_path / "one"), _losses(tmp_path / "two")
    assert len(a) == len(b) == 3
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-4, (a, b)
    # rank 0 wrote the usual checkpoint; its weights are the single process's to 1e-4
    p1, _ = planner_from_checkpoint(tmp_path / "one")
    p2, _ = planner_from_checkpoint(tmp_path / "two")
    for (n, x), (_, y) in zip(p1.state_dict().items(), p2.state_dict().items(), strict=True):
        assert torch.allclose(x, y, atol=1e-4), n
    assert json.loads((tmp_path / "two" / "config.json").read_text())["step"] == 3


def test_a_resumed_run_lands_on_the_uninterrupted_weights(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stopped after its step-2 checkpoint and resumed, a run ends on the weights of a run
    that was never stopped: the batches, the noise and the augmentation of a step do not
    depend on what the process did before (issue 11, training under kill -9)."""
    import drift.train as T

    section = yaml.safe_load((ROOT / "params.yaml").read_text())["train"]
    cfg = train_config(section, "quick")
    cfg = dataclasses.replace(
        cfg, batch_size=8, max_steps=4, val_every=3, val_samples=8, checkpoint_every=2,
        threads=1, num_workers=0, device="cpu", model={**cfg.model, **TINY},
    )  # fmt: skip
    train(tiny_dataset, tmp_path / "straight", "drift", None, cfg)

    def crash(*_a: object, **_k: object) -> None:
        raise KeyboardInterrupt  # at step 3, after the step-2 checkpoint

    with monkeypatch.context() as m:
        m.setattr(T, "validate", crash)
        with pytest.raises(KeyboardInterrupt):
            train(tiny_dataset, tmp_path / "stopped", "drift", None, cfg)
    state = torch.load(tmp_path / "stopped" / "last.pt", weights_only=True)
    assert int(state["step"]) == 2
    train(tiny_dataset, tmp_path / "stopped", "drift", None, cfg, resume=True)
    a, _ = planner_from_checkpoint(tmp_path / "straight")
    b, _ = planner_from_checkpoint(tmp_path / "stopped")
    for (n, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), n
