"""``drift eval``: plans over a split, scored by :mod:`drift.metrics`.

Writes ``metrics.json`` (at ``--out``) and, beside it, ``per_sample.parquet`` and
``trajectories.png`` (predicted vs GT over the LiDAR bird's-eye view, paper Fig. 3 style).
Use one folder per split so the per-sample files do not overwrite each other.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import DataLoader, Dataset

from drift import metrics as M
from drift.data import DataConfig, ShardDataset, batch_to, collate_with_ids
from drift.diffusion import Diffusion
from drift.models.registry import planner_from_checkpoint
from drift.train import resolve_device

if TYPE_CHECKING:
    from drift.models.base import Batch, Planner

PER_SAMPLE_FILE = "per_sample.parquet"
PLOT_FILE = "trajectories.png"


@dataclass
class EvalConfig:
    """params.yaml ``eval``.

    Attributes:
        sampler: ``ddim`` or ``ddpm``.
        steps: sampler steps (DDIM); None = all T.
        seed: seeds the sampler noise; the same seed gives the same plans.
        batch_size: rows planned at once.
        latency_runs: timed batch-1 plans (median reported).
        plot_samples: trajectories drawn in the PNG grid.
        device: ``cpu``, ``cuda`` or ``auto``.
        threads: torch intra-op threads on CPU (0 keeps torch's default); latency is
            reported with this count.
    """

    sampler: str = "ddim"
    steps: int | None = 10
    seed: int = 0
    batch_size: int = 64
    latency_runs: int = 20
    plot_samples: int = 12
    device: str = "auto"
    threads: int = 1


def data_config_for(meta: dict[str, Any], mcfg: M.MetricsConfig) -> DataConfig:
    """The training run's point cap with all obstacle points kept (metrics use every one)."""
    names = {f.name for f in dataclasses.fields(DataConfig)}
    saved = (meta.get("train_config") or {}).get("data") or {}
    cfg = DataConfig(**{k: v for k, v in saved.items() if k in names})
    return dataclasses.replace(
        cfg,
        max_obstacles=None,
        obstacle_z_min=mcfg.obstacle_z_min,
        obstacle_z_max=mcfg.obstacle_z_max,
    )


@torch.no_grad()
def predict(
    planner: Planner,
    ds: Dataset[dict[str, Any]],
    cfg: EvalConfig,
    device: torch.device,
) -> dict[str, Any]:
    """Plans for every row of ``ds``; returns predictions, GT, goals, obstacles, clouds, ids."""
    loader: DataLoader[Any] = DataLoader(ds, batch_size=cfg.batch_size, collate_fn=collate_with_ids)
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    out: dict[str, list[Any]] = {k: [] for k in ("pred", "gt", "goal", "ids", "obst", "points")}
    for batch, ids in loader:
        b = batch_to(batch, device)
        pred = planner.sample(b, sampler=cfg.sampler, steps=cfg.steps, generator=gen)
        out["pred"].append(pred.cpu().numpy())
        out["gt"].append(batch["traj"].numpy())
        out["goal"].append(batch["goal"].numpy())
        out["ids"].extend(ids)
        for key, src, mask in (
            ("obst", "obstacles", "obstacles_mask"),
            ("points", "points", "points_mask"),
        ):
            out[key].extend(
                o[m] for o, m in zip(batch[src].numpy(), batch[mask].numpy(), strict=True)
            )
    return {
        "pred": np.concatenate(out["pred"]),
        "gt": np.concatenate(out["gt"]),
        "goal": np.concatenate(out["goal"]),
        "ids": out["ids"],
        "obst": out["obst"],
        "points": out["points"],
    }


def measure_latency(
    planner: Planner, batch: Batch, sampler: str, steps: int | None, runs: int, seed: int = 0
) -> float:
    """Median seconds of one batch-1 plan (encoder + all denoising steps)."""
    one = {k: v[:1] for k, v in batch.items()}

    def plan() -> None:
        gen = torch.Generator(device=one["goal"].device).manual_seed(seed)
        planner.sample(one, sampler=sampler, steps=steps, generator=gen)
        if one["goal"].is_cuda:
            torch.cuda.synchronize()

    return M.latency(plan, runs=runs)


def plot_grid(res: dict[str, Any], path: Path, n: int, title: str) -> None:
    """Predicted (dark) vs GT (light grey) over the cloud's bird's-eye view, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.atomic import atomic_path

    n = max(1, min(n, len(res["ids"])))
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for i, ax in enumerate(axes.ravel()[:n]):
        pts, obst = res["points"][i], res["obst"][i]
        gt, pred, goal = res["gt"][i], res["pred"][i], res["goal"][i]
        span = max(4.0, float(np.abs(np.concatenate([gt, pred])).max()) + 2.0)
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="#bbbbbb", linewidths=0)
        ax.scatter(obst[:, 0], obst[:, 1], s=0.6, c="#444444", linewidths=0)
        ax.plot(*np.vstack([[0, 0], gt]).T, color="#999999", lw=3, alpha=0.7, label="GT")
        ax.plot(
            *np.vstack([[0, 0], pred]).T, color="#5b2a86", lw=1.5, marker=".", ms=3, label="plan"
        )
        ax.plot(goal[0], goal[1], "*", color="#d62728", ms=8)
        ax.set_xlim(-2.0, span)
        ax.set_ylim(-span / 2 - 1, span / 2 + 1)
        ax.set_aspect("equal")
        ax.set_title(res["ids"][i], fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def evaluate(
    ckpt: Path, shards: Path, split: str, out: Path, cfg: EvalConfig, mcfg: M.MetricsConfig
) -> dict[str, Any]:
    """Score checkpoint ``ckpt`` on ``split``; write metrics.json, per-sample Parquet, PNG."""
    from pipeline.atomic import write_json, write_table

    device = resolve_device(cfg.device)
    if cfg.threads > 0 and device.type == "cpu":
        torch.set_num_threads(cfg.threads)
    planner, meta = planner_from_checkpoint(ckpt, device)
    ds = ShardDataset(shards, split, data_config_for(meta, mcfg))
    res = predict(planner, ds, cfg, device)
    values = M.per_sample(res["pred"], res["gt"], res["goal"], res["obst"], mcfg)
    summary = M.summarize(values, mcfg)
    summary.update(
        M.against_straight_line(
            values["collided"], res["goal"], res["obst"], mcfg, res["gt"].shape[1]
        )
    )
    first, _ = collate_with_ids([ds[0]])
    lat = measure_latency(
        planner, batch_to(first, device), cfg.sampler, cfg.steps, cfg.latency_runs, cfg.seed
    )
    diffusion = getattr(planner, "diffusion", None)
    # other planners plan in one forward pass: deterministic (BC, S2TNet: "none") or
    # from one sampled latent (CVAE: "latent")
    sampler = cfg.sampler if isinstance(diffusion, Diffusion) else planner.sampling
    steps = (
        len(diffusion.timesteps(cfg.sampler, cfg.steps)) if isinstance(diffusion, Diffusion) else 1
    )
    result = {
        "model": meta.get("model"),
        "ablate": meta.get("ablate"),
        "split": split,
        **summary,
        "latency_s": lat,
        "latency_device": str(device)
        if device.type == "cpu"
        else torch.cuda.get_device_name(device),
        "latency_threads": torch.get_num_threads(),
        "sampler": sampler,
        "steps": steps,
        "seed": cfg.seed,
    }
    out = Path(out)
    write_json(out, result)
    table = pa.table(
        {
            "sample_id": pa.array(res["ids"], pa.string()),
            "fde": pa.array(values["fde"].astype(np.float32)),
            "collided": pa.array(values["collided"]),
            "success": pa.array(values["success"]),
            "jerk": pa.array(values["jerk"].astype(np.float32)),
            "lf": pa.array(values["lf"].astype(np.float32)),
        }
    )
    write_table(out.parent / PER_SAMPLE_FILE, table)
    title = (
        f"{meta.get('model')}{'-' + str(meta['ablate']) if meta.get('ablate') else ''} on {split}: "
        f"FDE {summary['FDE']:.3f} m, ISR {summary['ISR']:.1f} %, PCR {summary['PCR']:.1f} %"
    )
    plot_grid(res, out.parent / PLOT_FILE, cfg.plot_samples, title)
    return result
