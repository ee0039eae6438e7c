"""``drift train``: AdamW + warmup/cosine LR + grad clipping + EMA, curriculum, dvclive.

Run folder ``runs/NAME/``:

- ``model.pt``, ``config.json``, ``stats.json``: the EMA weights as a checkpoint
  (see :mod:`drift.models.registry`);
- ``last.pt``: tensors-only training state (raw weights, EMA, optimizer, step) for
  ``--resume``;
- ``dvclive/``: losses and validation metrics per step (``dvc plots`` reads them).

Configuration: the params.yaml ``train`` section, with ``train.presets.<preset>`` merged
over it (``quick``: CPU minutes; ``paper``: GPU-sized). The curriculum boundary
``stage1_epochs`` is kept as a fraction of ``epochs`` when ``--max-steps`` shortens a run,
so a short run still reaches stage 2.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from drift import distributed as D
from drift import metrics as M
from drift.data import DataConfig, ShardDataset, batch_to, collate, load_stats, seed_worker
from drift.errors import CheckpointError, DataError
from drift.losses import LossWeights
from drift.models.registry import build_planner, read_weights, save_checkpoint, write_weights

if TYPE_CHECKING:
    from drift.models.base import Planner

LAST_FILE = "last.pt"
#: the run's training figures (steps, seconds, samples/s, last losses, validation)
SUMMARY_FILE = "train_summary.json"
PRESETS = ("quick", "paper")


@dataclass
class TrainConfig:
    """One training run (params.yaml ``train`` merged with its preset).

    Attributes:
        preset: name of the preset merged in.
        seed: seeds torch, numpy, the shuffling and the validation sampler.
        epochs: passes over the train part.
        stage1_epochs: epochs of the imitation stage before the refinement stage.
        max_steps: hard cap on optimizer steps (None: epochs decide).
        batch_size: samples per step.
        lr: peak AdamW learning rate.
        weight_decay: AdamW weight decay.
        warmup_steps: linear warm-up before the cosine decay.
        min_lr_ratio: the cosine decays to lr * this.
        grad_clip: max global gradient norm.
        ema_decay: EMA of the weights (the checkpoint holds the EMA weights).
        num_workers: DataLoader workers.
        val_every: validate every this many steps (and at the end).
        val_samples: validation rows scored each time (the first ones, fixed).
        val_sampler: sampler used for validation plans.
        val_steps: sampler steps for validation plans.
        checkpoint_every: write the checkpoint + ``last.pt`` every this many steps.
        device: ``cpu``, ``cuda`` or ``auto`` (CUDA when present).
        threads: torch intra-op threads on CPU (0 keeps torch's default).
        loss: loss weights and the curriculum multipliers.
        data: point caps, obstacle band, validation fraction.
        model: model configuration (e.g. ``ssp``, ``gtgru``, ``diffusion`` for DRIFT).
        models: per-model overrides merged over ``model`` (e.g. ``models.bc: {...}``).
    """

    preset: str = "quick"
    seed: int = 0
    epochs: int = 40
    stage1_epochs: int = 25
    max_steps: int | None = None
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    ema_decay: float = 0.995
    num_workers: int = 0
    val_every: int = 200
    val_samples: int = 64
    val_sampler: str = "ddim"
    val_steps: int = 10
    checkpoint_every: int = 200
    device: str = "auto"
    threads: int = 0
    loss: LossWeights = field(default_factory=LossWeights)
    data: DataConfig = field(default_factory=DataConfig)
    model: dict[str, Any] = field(default_factory=dict)
    models: dict[str, Any] = field(default_factory=dict)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _fields(cls: type[Any], values: dict[str, Any]) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in names})


def train_config(
    section: dict[str, Any], preset: str | None = None, **overrides: Any
) -> TrainConfig:
    """Merge the ``train`` section with ``presets.<preset>`` and non-None ``overrides``."""
    name = preset or section.get("preset", "quick")
    presets = section.get("presets") or {}
    if name not in presets and name not in PRESETS:
        raise DataError(
            f"unknown train preset '{name}'; define train.presets.{name} in params.yaml"
        )
    base = {k: v for k, v in section.items() if k != "presets"}
    merged = _merge(base, presets.get(name) or {})
    merged.update({k: v for k, v in overrides.items() if v is not None})
    merged["preset"] = name
    cfg: TrainConfig = _fields(TrainConfig, merged)
    cfg.loss = _fields(LossWeights, merged.get("loss") or {})
    cfg.data = _fields(DataConfig, merged.get("data") or {})
    cfg.model = dict(merged.get("model") or {})
    cfg.models = dict(merged.get("models") or {})
    return cfg


def line_hit_weights(
    ds: ShardDataset, share: float | None, mcfg: M.MetricsConfig
) -> np.ndarray | None:
    """Per-row draw weights that give line-hit rows ``share`` of the draws (None: none).

    A row is a line hit when the straight line to its goal comes within the collision
    radius of its (capped) obstacle points. Reading every row once here fills the
    dataset's cache, which the first epoch would fill anyway.
    """
    if share is None:
        return None
    if not 0.0 < share < 1.0:
        raise DataError(f"train.data.line_hit_share: {share} is not in (0, 1); use e.g. 0.8")
    rows = [ds[(i, 0)] for i in range(len(ds))]
    goal = np.stack([r["goal"] for r in rows]) if rows else np.zeros((0, 2), np.float32)
    hit = M.line_collides(goal, [r["obstacles"] for r in rows], mcfg)
    frac = float(hit.mean()) if len(hit) else 0.0
    if frac in (0.0, 1.0):
        return None  # nothing to re-weight
    return np.where(hit, share / frac, (1.0 - share) / (1.0 - frac))


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when present, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise DataError("--device cuda asked for, but torch sees no CUDA device; use --device cpu")
    if name not in ("cpu", "cuda"):
        raise DataError(f"unknown device '{name}'; use cpu, cuda or auto")
    return torch.device(name)


def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Linear warm-up to 1, then cosine decay to ``min_ratio`` at ``total``."""
    if step < warmup:
        return (step + 1) / max(1, warmup)
    frac = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * frac))


class EMA:
    """Exponential moving average of a module's floating-point state."""

    def __init__(self, model: Planner, decay: float) -> None:
        self.decay = decay
        self.model: Planner = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        # short warm-up so early checkpoints are not dominated by the random init
        d = min(self.decay, (1 + step) / (10 + step))
        for e, m in zip(self.model.state_dict().values(), model.state_dict().values(), strict=True):
            if e.dtype.is_floating_point:
                e.mul_(d).add_(m.detach(), alpha=1 - d)
            else:
                e.copy_(m)


@torch.no_grad()
def validate(
    planner: Planner,
    loader: DataLoader[Any],
    device: torch.device,
    cfg: TrainConfig,
    mcfg: M.MetricsConfig,
) -> dict[str, float]:
    """Plans on the fixed validation rows, scored by :mod:`drift.metrics`."""
    planner.eval()
    preds, gts, goals = [], [], []
    obst: list[np.ndarray] = []
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    for batch in loader:
        b = batch_to(batch, device)
        pred = planner.sample(b, sampler=cfg.val_sampler, steps=cfg.val_steps, generator=gen)
        preds.append(pred.cpu().numpy())
        gts.append(batch["traj"].numpy())
        goals.append(batch["goal"].numpy())
        om = batch["obstacles_mask"].numpy()
        obst.extend(o[m] for o, m in zip(batch["obstacles"].numpy(), om, strict=True))
    res = M.evaluate(np.concatenate(preds), np.concatenate(gts), np.concatenate(goals), obst, mcfg)
    return {k: float(res[k]) for k in ("FDE", "PCR", "ISR", "LF", "Jerk")}


def _state(planner: Planner, ema: EMA, opt: torch.optim.Optimizer, step: int) -> dict[str, Any]:
    return {
        "model": planner.state_dict(),
        "ema": ema.model.state_dict(),
        "optimizer": opt.state_dict(),
        "step": torch.tensor(step),
    }


class _LossModule(torch.nn.Module):
    """A planner whose forward() is its training loss (what DDP wraps)."""

    def __init__(self, planner: Planner) -> None:
        super().__init__()
        self.planner = planner

    def forward(self, batch: Any, weights: Any) -> dict[str, torch.Tensor]:
        return self.planner.loss(batch, weights)  # type: ignore[no-any-return]


def train(
    shards: Path,
    out: Path,
    model: str,
    ablate: str | None,
    cfg: TrainConfig,
    mcfg: M.MetricsConfig | None = None,
    resume: bool = False,
    nproc: int = 1,
) -> dict[str, Any]:
    """Train one planner; returns a summary (steps, throughput, last losses, validation).

    ``nproc`` > 1 trains data-parallel in that many processes (:mod:`drift.distributed`)
    with the same global batch; under ``torchrun`` (RANK and WORLD_SIZE set) this process
    is one of them. Rank 0 validates, logs and writes the checkpoints; the summary of
    rank 0 is returned.
    """
    if nproc > 1 and D.from_env() is None:
        if cfg.batch_size % nproc:
            raise DataError(
                f"--nproc {nproc}: train.batch_size {cfg.batch_size} does not split into "
                f"{nproc} equal shares; pick a batch size divisible by {nproc}"
            )
        D.spawn(nproc, _train_rank, shards, out, model, ablate, cfg, mcfg, resume)
        summary: dict[str, Any] = json.loads((Path(out) / SUMMARY_FILE).read_text())
        return summary
    return _train(shards, out, model, ablate, cfg, mcfg, resume)


def _train_rank(*args: Any) -> None:
    """One rank of a spawned data-parallel run (its summary is written by rank 0)."""
    _train(*args)


def _train(
    shards: Path,
    out: Path,
    model: str,
    ablate: str | None,
    cfg: TrainConfig,
    mcfg: M.MetricsConfig | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    from dvclive.live import Live

    from pipeline.cliutil import info, progress

    mcfg = mcfg or M.MetricsConfig()
    device = resolve_device(cfg.device)
    rank, world = D.from_env() or (0, 1)
    main = rank == 0
    if world > 1:
        D.init(rank, world, device)
        if device.type == "cuda":
            device = torch.device("cuda", torch.cuda.current_device())
    if cfg.threads > 0 and device.type == "cpu":
        torch.set_num_threads(max(1, cfg.threads // world))
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    out = Path(out)
    stats = load_stats(shards)
    train_ds = ShardDataset(shards, "train", cfg.data, part="train")
    train_ds.aug_seed = cfg.seed
    val_cfg = dataclasses.replace(cfg.data, max_obstacles=None, augment=False)
    val_ds = ShardDataset(shards, "train", val_cfg, part="val", share=train_ds)
    if len(train_ds) == 0:
        raise DataError(f"{shards}: the train split has no rows outside the validation hold-out")
    if len(val_ds) == 0:
        # a tiny split can hash every row into train; validate on train rows then
        val_ds = ShardDataset(shards, "train", val_cfg, part="train", share=train_ds)
    val_idx = list(range(min(cfg.val_samples, len(val_ds))))
    val_loader: DataLoader[Any] = DataLoader(
        torch.utils.data.Subset(val_ds, val_idx), batch_size=cfg.batch_size, collate_fn=collate
    )
    sampler = D.GlobalBatchSampler(
        len(train_ds),
        cfg.batch_size,
        cfg.seed,
        rank=rank,
        world=world,
        drop_last=len(train_ds) > cfg.batch_size,
        weights=line_hit_weights(train_ds, cfg.data.line_hit_share, mcfg),
    )
    loader: DataLoader[Any] = DataLoader(
        train_ds,
        batch_sampler=sampler,
        collate_fn=collate,
        num_workers=cfg.num_workers,
        worker_init_fn=seed_worker,
        persistent_workers=cfg.num_workers > 0,
    )
    model_cfg = _merge(cfg.model, cfg.models.get(model) or {})
    if model == "drift":
        model_cfg["loss"] = dataclasses.asdict(cfg.loss)
    planner = build_planner(model, ablate, model_cfg, stats).to(device)
    ema = EMA(planner, cfg.ema_decay)
    opt = torch.optim.AdamW(planner.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, sampler.batches())
    total = steps_per_epoch * cfg.epochs
    if cfg.max_steps is not None:
        total = min(total, cfg.max_steps)
    stage1_steps = round(total * cfg.stage1_epochs / max(1, cfg.epochs))
    step = 0
    last = out / LAST_FILE
    if resume:
        if not last.is_file():
            raise CheckpointError(f"{last}: nothing to resume from; run without --resume first")
        state = read_weights(last, device)
        planner.load_state_dict(state["model"])
        ema.model.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        step = int(state["step"])
        # the resumed run sees the batches the uninterrupted one would have seen next
        sampler.epoch, sampler.skip = divmod(step, steps_per_epoch)
    losses_of: Any = planner.loss
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        # DDP averages the gradients of its forward(); the loss is the planner's loss
        losses_of = DistributedDataParallel(
            _LossModule(planner), find_unused_parameters=True, broadcast_buffers=False
        )
    meta = {
        "model": model,
        "ablate": ablate,
        "train_config": dataclasses.asdict(cfg),
        "metrics_config": dataclasses.asdict(mcfg),
        "shards": str(shards),
    }
    out.mkdir(parents=True, exist_ok=True)
    live = (
        Live(dir=str(out / "dvclive"), resume=resume, save_dvc_exp=False, dvcyaml=False)
        if main
        else None
    )
    val: dict[str, float] = {}
    logs: dict[str, float] = {}
    t0 = time.perf_counter()
    start_step = step
    seen = 0

    def checkpoint() -> None:
        if not main:
            return
        save_checkpoint(out, ema.model, {**meta, "step": step}, stats)
        write_weights(_state(planner, ema, opt, step), last)

    with progress() as bar:
        task = bar.add_task(
            f"train {model}{'-' + ablate if ablate else ''}", total=total, loss=None
        )
        bar.update(task, completed=step)
        while step < total:
            for batch in loader:
                if step >= total:
                    break
                planner.train()
                for g in opt.param_groups:
                    g["lr"] = cfg.lr * lr_factor(step, cfg.warmup_steps, total, cfg.min_lr_ratio)
                stage = 1 if step < stage1_steps else 2
                b = int(batch["traj"].shape[0])
                offset = sampler.shares(b * world)[rank][0]
                with D.step_noise(cfg.seed, step, b * world, offset):
                    losses = losses_of(batch_to(batch, device), cfg.loss.stage(stage))
                opt.zero_grad(set_to_none=True)
                losses["loss"].backward()
                gnorm = torch.nn.utils.clip_grad_norm_(planner.parameters(), cfg.grad_clip)
                opt.step()
                ema.update(planner, step)
                step += 1
                seen += b * world
                logs = {f"train/{k}": D.mean(float(v.detach()), world) for k, v in losses.items()}
                logs["train/grad_norm"] = float(gnorm)
                logs["train/lr"] = opt.param_groups[0]["lr"]
                logs["train/stage"] = float(stage)
                if live is not None:
                    for k, v in logs.items():
                        live.log_metric(k, v)
                if main and (step % cfg.val_every == 0 or step == total):
                    val = validate(ema.model, val_loader, device, cfg, mcfg)
                    for k, v in val.items():
                        live.log_metric(f"val/{k}", v)  # type: ignore[union-attr]
                if live is not None:
                    live.next_step()
                if step % cfg.checkpoint_every == 0 or step == total:
                    checkpoint()
                bar.update(task, completed=step, loss=logs.get("train/loss"))
    elapsed = time.perf_counter() - t0
    if step == start_step:
        checkpoint()
    if live is not None:
        live.end()
    throughput = seen / elapsed if elapsed > 0 and seen else 0.0
    summary = {
        "steps": step,
        "seconds": round(elapsed, 2),
        "samples_per_s": round(throughput, 2),
        "device": str(device),
        "threads": torch.get_num_threads(),
        "nproc": world,
        "train_rows": len(train_ds),
        "val_rows": len(val_idx),
        "last": logs,
        "val": val,
    }
    if world > 1:
        import torch.distributed as dist

        # the replicas must hold the same weights: rank 0's copy against every rank's
        flat = torch.cat([p.detach().reshape(-1) for p in planner.parameters()])
        ref = flat.clone()
        dist.broadcast(ref, 0)
        diff = (flat - ref).abs().max().reshape(1)
        dist.all_reduce(diff, op=dist.ReduceOp.MAX)
        summary["replica_max_abs_diff"] = float(diff.item())
        dist.destroy_process_group()
    if not main:
        return summary
    from pipeline.atomic import write_json

    write_json(out / SUMMARY_FILE, summary)
    info(
        f"trained {model} for {step} steps in {elapsed:.1f} s ({throughput:.1f} samples/s); "
        f"val FDE {val.get('FDE', float('nan')):.3f} m, ISR {val.get('ISR', float('nan')):.1f} %"
    )
    return summary
