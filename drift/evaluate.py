"""``drift eval``: plans over a split, scored by :mod:`drift.metrics`.

Writes ``metrics.json`` (at ``--out``) and, beside it, ``per_sample.parquet`` and
``trajectories.png`` (predicted vs GT over the LiDAR bird's-eye view, paper Fig. 3 style).
Use one folder per split so the per-sample files do not overwrite each other.

Besides Table I's numbers, ``metrics.json`` holds the diagnostics that tell whether a
planner uses the scene at all:

- ``PCR_line_hits`` / ``PCR_line_clear``: its PCR where the straight line to the goal
  collides, and where it does not (:func:`drift.metrics.against_straight_line`);
- ``encoder_visibility``: the share of line-hit samples whose first hit (the first point
  of the densified straight line within the collision radius of an obstacle point) lies
  within ``visibility_radius_m`` of one of the encoder's nodes; a planner cannot steer
  around an obstacle its encoder never shows it;
- ``plan_spread_m``: the mean distance between two plans of the same sample under two
  sampler seeds, over the first ``spread_samples`` rows (0 for a deterministic planner,
  and for a diffusion planner whose denoiser ignores x_t);
- with ``--shuffle-scenes``, every sample's cloud is swapped for another anchor's before
  planning, while the metrics still score against the sample's own obstacles: a planner
  that reads the scene gets worse, one that follows the goal alone does not.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import DataLoader, Dataset, Subset

from drift import metrics as M
from drift.data import DataConfig, ShardDataset, batch_to, collate_with_ids
from drift.diffusion import Diffusion
from drift.models.base import Planner
from drift.models.reference import LINE, Refined, StraightLine
from drift.models.registry import planner_from_checkpoint
from drift.refine import RefineConfig
from drift.train import resolve_device
from pipeline.cliutil import progress

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence

    from drift.models.base import Batch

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
        threads: torch intra-op threads on CPU for planning the split (0 keeps torch's
            default). The plans do not depend on it (the same per-sample bytes at 1 and 2
            threads).
        latency_threads: torch threads on CPU while the latency is timed (0: ``threads``),
            so that every row's latency is measured alike whatever ``threads`` is.
        spread_samples: rows re-planned with a second seed for ``plan_spread_m`` (0: off).
        train_max_samples: on the train split, score this many rows spread evenly over it
            (train is scored to tell memorising from not seeing; None: all rows).
        visibility_radius_m: a line's first hit is "seen" when an encoder node lies this
            close (xy).
        shuffle_scenes: swap every sample's cloud for another anchor's (seeded).
        refine: bend every plan away from the planner's own obstacle points
            (:mod:`drift.refine`; the row's ``variant`` becomes ``refined``).
        refinement: the refinement's settings.
    """

    sampler: str = "ddim"
    steps: int | None = 10
    seed: int = 0
    batch_size: int = 64
    latency_runs: int = 20
    plot_samples: int = 12
    device: str = "auto"
    threads: int = 1
    latency_threads: int = 1
    spread_samples: int = 128
    train_max_samples: int | None = 512
    visibility_radius_m: float = 0.5
    shuffle_scenes: bool = False
    refine: bool = False
    refinement: RefineConfig = field(default_factory=RefineConfig)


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


#: what a row's scene is (drift.data.scene_arrays): swapped whole by SceneShuffled
SCENE_KEYS = ("points", "points_frame", "points_hag", "points_obst", "obstacles")


class SceneShuffled(Dataset[dict[str, Any]]):
    """``ds`` with every row's cloud (points, frames, heights above ground, obstacle flags,
    obstacles) taken from another anchor.

    Rows of one anchor share a cloud (they differ by goal), so the swap is a seeded
    derangement of the anchors: each anchor gets the cloud of the next one in a random
    cyclic order, never its own. The row's own obstacles stay under ``own_obstacles``,
    which is what the metrics score against.
    """

    def __init__(self, ds: ShardDataset, seed: int) -> None:
        self.ds = ds
        ids = ds.sample_ids()
        keys = [sid.rsplit(":", 1)[0] for sid in ids]
        first: dict[str, int] = {}
        for i, k in enumerate(keys):
            first.setdefault(k, i)
        anchors = sorted(first)
        order = [anchors[i] for i in np.random.default_rng(seed).permutation(len(anchors))]
        donor_of = {a: order[(j + 1) % len(order)] for j, a in enumerate(order)}
        self.donor = np.array([first[donor_of[k]] for k in keys], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict[str, Any]:
        row = dict(self.ds[i])
        donor = self.ds[int(self.donor[i])]
        row["own_obstacles"] = row["obstacles"]
        # every per-point array of the cloud moves with it: the heights above ground and
        # obstacle flags (the pillar nodes' features) are index-aligned with the points
        for key in SCENE_KEYS:
            row[key] = donor[key]
        return row


def _collate_eval(
    rows: list[dict[str, Any]],
) -> tuple[Batch, list[str], list[np.ndarray]]:
    batch, ids = collate_with_ids(rows)
    own = [np.asarray(r.get("own_obstacles", r["obstacles"])) for r in rows]
    return batch, ids, own


def _encoder_owner(planner: Planner) -> Planner | None:
    """The planner (or the planner it wraps) whose ``encode`` its ``sample`` calls."""
    base = getattr(planner, "base", None)
    while isinstance(base, Planner):
        planner, base = base, getattr(base, "base", None)
    return planner if callable(getattr(planner, "encode", None)) else None


@contextlib.contextmanager
def _recorded_encodings(owner: Planner | None) -> Iterator[list[Any]]:
    """Record what ``owner.encode`` returns while the block runs: the node diagnostics
    reuse the encoding that planning computed instead of encoding every batch twice."""
    seen: list[Any] = []
    if owner is None:
        yield seen
        return
    encode: Any = owner.encode

    def recording(batch: Batch) -> Any:
        enc = encode(batch)
        seen.append(enc)
        return enc

    object.__setattr__(owner, "encode", recording)  # an instance attribute, over the method
    try:
        yield seen
    finally:
        object.__delattr__(owner, "encode")


def _node_xy(planner: Planner, batch: Batch, enc: Any) -> list[np.ndarray] | None:
    """Each sample's encoder node positions (xy) from the encoding ``enc`` that
    ``planner.sample(batch)`` computed, or None for a planner without nodes."""
    node_xyz = getattr(enc, "node_xyz", None)
    node_mask = getattr(enc, "node_mask", None)
    if node_xyz is None or node_mask is None:
        return None
    _, rot = planner.frame_in(batch)
    node_xyz = planner.frame_out(node_xyz, rot)
    xyz, mask = node_xyz.cpu().numpy(), node_mask.cpu().numpy()
    return [x[m, :2] for x, m in zip(xyz, mask, strict=True)]


@torch.no_grad()
def predict(
    planner: Planner,
    ds: Dataset[dict[str, Any]],
    cfg: EvalConfig,
    device: torch.device,
    *,
    seed: int | None = None,
    nodes: bool = False,
    label: str = "plan",
) -> dict[str, Any]:
    """Plans for every row of ``ds``; returns predictions, GT, goals, obstacles, clouds, ids.

    ``obst`` holds each row's own obstacle points (what it is scored against, also under
    :class:`SceneShuffled`); with ``nodes`` the encoder's node positions come back too.
    """
    loader: DataLoader[Any] = DataLoader(ds, batch_size=cfg.batch_size, collate_fn=_collate_eval)
    gen = torch.Generator(device=device).manual_seed(cfg.seed if seed is None else seed)
    out: dict[str, list[Any]] = {
        k: [] for k in ("pred", "gt", "goal", "ids", "obst", "points", "nodes")
    }
    owner = _encoder_owner(planner) if nodes else None
    bar = progress()
    task = bar.add_task(label, total=len(loader))
    with bar:
        for batch, ids, own in loader:
            b = batch_to(batch, device)
            with _recorded_encodings(owner) as encodings:
                pred = planner.sample(b, sampler=cfg.sampler, steps=cfg.steps, generator=gen)
            out["pred"].append(pred.cpu().numpy())
            out["gt"].append(batch["traj"].numpy())
            out["goal"].append(batch["goal"].numpy())
            out["ids"].extend(ids)
            out["obst"].extend(own)
            pts, pmask = batch["points"].numpy(), batch["points_mask"].numpy()
            out["points"].extend(p[m] for p, m in zip(pts, pmask, strict=True))
            if nodes:
                xy = _node_xy(planner, b, encodings[0]) if encodings else None
                out["nodes"].extend(xy if xy is not None else [None] * len(ids))
            bar.advance(task)
    return {
        "pred": np.concatenate(out["pred"]),
        "gt": np.concatenate(out["gt"]),
        "goal": np.concatenate(out["goal"]),
        "ids": out["ids"],
        "obst": out["obst"],
        "points": out["points"],
        # a planner without an encoder (the straight line) has no nodes: no visibility
        "nodes": out["nodes"] if nodes and any(n is not None for n in out["nodes"]) else None,
    }


def first_line_hits(
    goal: np.ndarray, obstacles: list[np.ndarray], mcfg: M.MetricsConfig, m: int
) -> list[np.ndarray | None]:
    """Per sample, the first point of the densified straight line (origin → goal) that
    lies within the collision radius of an obstacle point (PCR's test), or None where the
    line is clear."""
    from pipeline.geometry.obstacles import first_hit

    lines = M.with_origin(M.straight_line(goal, m))
    return [
        first_hit(
            line, np.asarray(obst).reshape(-1, 3)[:, :2], mcfg.collision_radius, mcfg.densify_m
        )
        for line, obst in zip(lines, obstacles, strict=True)
    ]


def encoder_visibility(
    hits: list[np.ndarray | None], nodes: list[np.ndarray | None] | None, radius: float
) -> float | None:
    """% of line-hit samples whose first hit lies within ``radius`` (xy) of a node."""
    if nodes is None:
        return None
    seen = [
        bool(n is not None and len(n) and np.min(np.linalg.norm(n - h, axis=1)) <= radius)
        for h, n in zip(hits, nodes, strict=True)
        if h is not None
    ]
    return float(100.0 * np.mean(seen)) if seen else None


def plan_spread(
    planner: Planner, ds: Dataset[dict[str, Any]], first: np.ndarray, cfg: EvalConfig, dev: Any
) -> float | None:
    """Mean waypoint distance between ``first`` (plans of the first rows) and a re-plan of
    the same rows with seed + 1."""
    k = min(cfg.spread_samples, len(first))
    if k <= 0:
        return None
    again = predict(
        planner, Subset(ds, range(k)), cfg, dev, seed=cfg.seed + 1, label="plan spread (seed + 1)"
    )["pred"]
    return float(np.linalg.norm(again - first[:k], axis=-1).mean())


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


def frame_axes(ax: Any, *paths: np.ndarray, pad_m: float = 1.5, min_half_m: float = 3.0) -> float:
    """Square, equal-axis limits around the origin and every given (…, 2) array of points,
    so plans that go backward or sideways stay in view; returns the half-width (m)."""
    xy = np.concatenate([np.zeros((1, 2))] + [np.asarray(p).reshape(-1, 2) for p in paths])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = (lo + hi) / 2
    half = max(min_half_m, float((hi - lo).max()) / 2 + pad_m)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    return half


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
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="#bbbbbb", linewidths=0)
        ax.scatter(obst[:, 0], obst[:, 1], s=0.6, c="#444444", linewidths=0)
        ax.plot(*np.vstack([[0, 0], gt]).T, color="#999999", lw=3, alpha=0.7, label="GT")
        ax.plot(
            *np.vstack([[0, 0], pred]).T, color="#5b2a86", lw=1.5, marker=".", ms=3, label="plan"
        )
        ax.plot(goal[0], goal[1], "*", color="#d62728", ms=8)
        frame_axes(ax, gt, pred, goal)
        ax.set_title(res["ids"][i], fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def subset_rows(shards: Path, name: str, ids: list[str]) -> np.ndarray:
    """Indices into ``ids`` (a split's rows, in order) of the samples that split ``name``
    holds (``shards/name``'s sample ids), e.g. the challenge subset of test."""
    import pyarrow.parquet as pq

    from drift.data import split_files
    from drift.errors import DataError
    from drift.params import check_split_has_rows

    check_split_has_rows(shards, name)
    wanted: set[str] = set()
    for f in split_files(shards, name):
        wanted.update(pq.read_table(f, columns=["sample_id"]).column(0).to_pylist())
    rows = np.array([i for i, sid in enumerate(ids) if sid in wanted], dtype=np.int64)
    if len(rows) != len(wanted):
        raise DataError(
            f"{Path(shards) / name}: {len(wanted) - len(rows)} of its {len(wanted)} samples are "
            f"not in the split it is scored from; rebuild it (drift-data filter-challenge)"
        )
    return rows


def _take(res: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """The rows ``rows`` of :func:`predict`'s output."""
    out: dict[str, Any] = {}
    for k, v in res.items():
        if v is None:
            out[k] = None
        elif isinstance(v, np.ndarray):
            out[k] = v[rows]
        else:
            out[k] = [v[int(i)] for i in rows]
    return out


def evaluate(
    ckpt: Path,
    shards: Path,
    split: str,
    out: Path,
    cfg: EvalConfig,
    mcfg: M.MetricsConfig,
    subsets: Sequence[tuple[str, Path]] = (),
) -> dict[str, Any]:
    """Score checkpoint ``ckpt`` on ``split``; write metrics.json, per-sample Parquet, PNG.

    Each ``(name, out)`` of ``subsets`` is a split whose samples all lie in ``split``
    (the challenge subset of test): it is scored from the same plans, into its own
    metrics.json, per-sample Parquet and PNG, instead of being planned again. Its
    ``plan_spread_m`` is None (``spread_samples`` 0): the spread is measured on ``split``.
    """
    device = resolve_device(cfg.device)
    if cfg.threads > 0 and device.type == "cpu":
        torch.set_num_threads(cfg.threads)
    planner: Planner
    if str(ckpt) == LINE and not Path(ckpt).is_dir():
        planner, meta = StraightLine().to(device), {"model": LINE, "ablate": None}
    else:
        planner, meta = planner_from_checkpoint(ckpt, device)
    if cfg.refine:
        planner = Refined(planner, cfg.refinement)
    full = ShardDataset(shards, split, data_config_for(meta, mcfg))
    ds: Dataset[dict[str, Any]] = SceneShuffled(full, cfg.seed) if cfg.shuffle_scenes else full
    ids = full.sample_ids()
    cap = cfg.train_max_samples if split == "train" else None
    if cap is not None and len(full) > cap:
        keep = sorted({int(i) for i in np.linspace(0, len(full) - 1, cap).round()})
        ds = Subset(ds, keep)
        ids = [ids[i] for i in keep]
    # checked before planning: a subset that is not part of this split fails at once
    subset_idx = [(name, sub_out, subset_rows(shards, name, ids)) for name, sub_out in subsets]
    what = f"eval {meta.get('model')}{'-' + str(meta['ablate']) if meta.get('ablate') else ''}"
    res = predict(planner, ds, cfg, device, nodes=True, label=f"{what} {split}")
    values = M.per_sample(res["pred"], res["gt"], res["goal"], res["obst"], mcfg)
    horizon = res["gt"].shape[1]
    # the straight line's first hits give its collision flags too (one pass, not two)
    hits = first_line_hits(res["goal"], res["obst"], mcfg, horizon)
    spread = plan_spread(planner, ds, res["pred"], cfg, device)
    spread_n = min(cfg.spread_samples, len(res["pred"]))
    first, _ = collate_with_ids([full[0]])
    planning_threads = torch.get_num_threads()
    if cfg.latency_threads > 0 and device.type == "cpu":
        torch.set_num_threads(cfg.latency_threads)
    try:
        latency_threads = torch.get_num_threads()
        lat = measure_latency(
            planner, batch_to(first, device), cfg.sampler, cfg.steps, cfg.latency_runs, cfg.seed
        )
    finally:
        torch.set_num_threads(planning_threads)
    diffusion = getattr(planner, "diffusion", None)
    # other planners plan in one forward pass: deterministic (BC, S2TNet: "none") or
    # from one sampled latent (CVAE: "latent")
    sampler = cfg.sampler if isinstance(diffusion, Diffusion) else planner.sampling
    steps = (
        len(diffusion.timesteps(cfg.sampler, cfg.steps)) if isinstance(diffusion, Diffusion) else 1
    )
    common = {
        "model": meta.get("model"),
        "ablate": meta.get("ablate"),
        "latency_s": lat,
        "latency_device": str(device)
        if device.type == "cpu"
        else torch.cuda.get_device_name(device),
        "latency_threads": latency_threads,
        "threads": planning_threads,
        "sampler": sampler,
        "steps": steps,
        "seed": cfg.seed,
    }
    result = _write_scores(split, Path(out), res, values, hits, spread, spread_n, common,
                           cfg, mcfg)  # fmt: skip
    for name, sub_out, rows in subset_idx:
        sub_values = {k: v[rows] for k, v in values.items()}
        _write_scores(name, Path(sub_out), _take(res, rows), sub_values,
                      [hits[int(i)] for i in rows], None, 0, common, cfg, mcfg)  # fmt: skip
    return result


def _write_scores(
    split: str,
    out: Path,
    res: dict[str, Any],
    values: dict[str, np.ndarray],
    hits: list[np.ndarray | None],
    spread: float | None,
    spread_n: int,
    common: dict[str, Any],
    cfg: EvalConfig,
    mcfg: M.MetricsConfig,
) -> dict[str, Any]:
    """One split's metrics.json, per-sample Parquet and trajectory PNG from its plans."""
    from pipeline.atomic import write_json, write_table

    summary = M.summarize(values, mcfg)
    horizon = res["gt"].shape[1]
    line = np.array([h is not None for h in hits], dtype=bool)
    summary.update(
        M.against_straight_line(
            values["collided"], res["goal"], res["obst"], mcfg, horizon, line=line
        )
    )
    summary["encoder_visibility"] = encoder_visibility(hits, res["nodes"], cfg.visibility_radius_m)
    summary["line_hit_samples"] = int(sum(h is not None for h in hits))
    summary["plan_spread_m"] = spread
    summary["spread_samples"] = spread_n
    summary["scene_shuffled"] = bool(cfg.shuffle_scenes)
    summary["refined"] = bool(cfg.refine)
    parts = [v for v, on in (("refined", cfg.refine), ("scene_shuffled", cfg.shuffle_scenes)) if on]
    if parts:
        summary["variant"] = "_".join(parts)
    if cfg.refine:
        summary["refinement"] = dataclasses.asdict(cfg.refinement)
    result = {"split": split, **summary, **common}  # written with sorted keys
    write_json(out, result)
    table = pa.table(
        {
            "sample_id": pa.array(res["ids"], pa.string()),
            "fde": pa.array(values["fde"].astype(np.float32)),
            "collided": pa.array(values["collided"]),
            "success": pa.array(values["success"]),
            "jerk": pa.array(values["jerk"].astype(np.float32)),
            "lf": pa.array(values["lf"].astype(np.float32)),
            "line_hits": pa.array([h is not None for h in hits]),
        }
    )
    write_table(out.parent / PER_SAMPLE_FILE, table)
    variant = "".join(
        text
        for text, on in ((" refined", cfg.refine), (" (scenes shuffled)", cfg.shuffle_scenes))
        if on
    )
    title = (
        f"{common['model']}{'-' + str(common['ablate']) if common['ablate'] else ''}{variant}"
        f" on {split}: "
        f"FDE {summary['FDE']:.3f} m, ISR {summary['ISR']:.1f} %, PCR {summary['PCR']:.1f} %"
    )
    plot_grid(res, out.parent / PLOT_FILE, cfg.plot_samples, title)
    return result
