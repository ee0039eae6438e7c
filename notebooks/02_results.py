# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 02 · Results
#
# The paper's Table I as `drift report` wrote it, its plots, and two checkpoints compared
# on the same samples.
#
# Environment: `DRIFT_REPORTS` (default `reports/`), `DRIFT_RUNS` (`runs/`),
# `DRIFT_DATASET` (`dataset/`). Regenerate the inputs with `dvc repro` or `drift report`.

# %%
# %matplotlib inline
import json
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import polars as pl
import torch
from IPython.display import Image, Markdown, display

from drift import metrics as M
from drift.data import ShardDataset, collate
from drift.evaluate import data_config_for
from drift.models.registry import planner_from_checkpoint


def project_path(env: str, default: str) -> Path:
    """The folder named by ``env``, else ``default`` beside the project root."""
    if env in os.environ:
        return Path(os.environ[env])
    here = Path.cwd()
    return here / default if (here / default).exists() else here.parent / default


REPORTS = project_path("DRIFT_REPORTS", "reports")
RUNS = project_path("DRIFT_RUNS", "runs")
DATASET = project_path("DRIFT_DATASET", "dataset")

# %% [markdown]
# ## Table I

# %%
display(Markdown((REPORTS / "results.md").read_text()))

# %%
results = json.loads((REPORTS / "results.json").read_text())
table = pl.DataFrame(
    [
        {"split": split, "method": row["label"], **{k: row[k] for k in ("ISR", "PCR", "LF", "FDE", "Jerk", "latency_s")}}
        for split, rows in results.items()
        for row in rows.values()
    ]
)
table

# %% [markdown]
# ## Plots: docking success vs FDE threshold, and the FDE–Jerk trade-off

# %%
for png in ("success_vs_fde.png", "fde_jerk.png"):
    path = REPORTS / "plots" / png
    if path.is_file():
        display(Image(filename=str(path)))

# %%
curve = pl.read_csv(REPORTS / "plots" / "success_vs_fde_test.csv")
fig, ax = plt.subplots(figsize=(5, 3.5))
for col in curve.columns[1:]:
    ax.plot(curve["threshold_m"], curve[col], label=col)
ax.set_xlabel("FDE threshold (m)")
ax.set_ylabel("success (%)")
ax.legend(fontsize=7)

# %% [markdown]
# ## Two checkpoints on the same samples
#
# The first two run folders that hold a checkpoint (`config.json` + `model.pt`), planned
# with the same seed on the same challenge rows, scored with `drift.metrics`.

# %%
ckpts = sorted(p for p in RUNS.iterdir() if (p / "config.json").is_file() and (p / "model.pt").is_file())[:2]
split = "challenge" if (DATASET / "challenge").is_dir() else "test"
mcfg = M.MetricsConfig()
plans = {}
for ckpt in ckpts:
    planner, meta = planner_from_checkpoint(ckpt)
    ds = ShardDataset(DATASET, split, data_config_for(meta, mcfg))
    rows = [ds[i] for i in range(min(4, len(ds)))]
    batch = collate(rows)
    with torch.no_grad():
        pred = planner.sample(batch, sampler="ddim", steps=10, generator=torch.Generator().manual_seed(0))
    plans[ckpt.name] = pred.numpy()
gt, goal = batch["traj"].numpy(), batch["goal"].numpy()
pl.DataFrame({"sample_id": [r["sample_id"] for r in rows], **{name: M.fde(p, goal) for name, p in plans.items()}})

# %%
fig, axes = plt.subplots(1, len(rows), figsize=(3.5 * len(rows), 3.5), squeeze=False)
for i, ax in enumerate(axes[0]):
    pts = rows[i]["points"]
    ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="#bbbbbb")
    ax.plot(*np.vstack([[0, 0], gt[i]]).T, color="#999999", lw=3, label="GT")
    for name, p in plans.items():
        ax.plot(*np.vstack([[0, 0], p[i]]).T, lw=1.2, marker=".", ms=3, label=name)
    ax.plot(*goal[i], "*", color="tab:red", ms=8)
    ax.set_aspect("equal")
    ax.set_title(rows[i]["sample_id"], fontsize=8)
axes[0, 0].legend(fontsize=7)
fig.tight_layout()
