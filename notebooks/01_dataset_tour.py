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
# # 01 · Dataset tour
#
# What the shards hold: split sizes, the per-feature stats the planners normalize with,
# a few samples (LiDAR bird's-eye view, the A* label, the expert's own path, the goal),
# and the challenge statistics with the thresholds that define the challenge subset.
#
# Set `DRIFT_DATASET` to a shards directory (default: `dataset/` of the project).

# %%
# %matplotlib inline
import json
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import polars as pl
import yaml


def project_path(env: str, default: str) -> Path:
    """The folder named by ``env``, else ``default`` beside the project root."""
    if env in os.environ:
        return Path(os.environ[env])
    here = Path.cwd()
    return here / default if (here / default).exists() else here.parent / default


DATASET = project_path("DRIFT_DATASET", "dataset")
PARAMS = project_path("DRIFT_PARAMS", "params.yaml")
print("dataset:", DATASET.resolve())

# %% [markdown]
# ## Splits and metadata

# %%
info = json.loads((DATASET / "meta" / "info.json").read_text())
stats = json.loads((DATASET / "meta" / "stats.json").read_text())
print("schema_version:", info.get("schema_version"))
print("bags:", info.get("bag_ids") or info.get("source_bag_ids"))
SPLITS = [s for s in ("train", "test", "challenge") if (DATASET / s).is_dir()]
COLUMNS = ["sample_id", "split", "width_m", "clutter", "expert_jerk", "length_ratio", "challenge"]
frames = {s: pl.read_parquet(sorted((DATASET / s).glob("*.parquet")), columns=COLUMNS) for s in SPLITS}
pl.DataFrame({"split": SPLITS, "rows": [frames[s].height for s in SPLITS]})

# %%
def rounded(values: list[float | None]) -> str:
    """Per-channel values for display (a feature without data has nulls)."""
    return str([None if x is None else round(float(x), 2) for x in values])


pl.DataFrame(
    [
        {"feature": k, "min": rounded(v["min"]), "max": rounded(v["max"]), "count": v.get("count")}
        # stats.json is flat {feature: {...}} or nested under "features"
        for k, v in (stats.get("features") or stats).items()
        if isinstance(v, dict) and "min" in v
    ]
)

# %% [markdown]
# ## A few samples
#
# Grey: the merged LiDAR cloud (3 scans in the anchor's frame); dark: points in the obstacle
# band; blue: the A* label `traj_gt`; orange: the expert's driven path when the log had
# one; red star: `goal_local`.

# %%
split = "challenge" if "challenge" in SPLITS and frames["challenge"].height else SPLITS[0]
files = sorted((DATASET / split).glob("*.parquet"))
rows = pl.read_parquet(files[0], columns=["sample_id", "lidar_xyz", "traj_gt", "traj_expert", "goal_local"])
n = min(4, rows.height)
fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.6), squeeze=False)
for ax, row in zip(axes[0], rows.head(n).iter_rows(named=True)):
    xyz = np.asarray(row["lidar_xyz"], dtype=np.float32).reshape(-1, 3)
    gt = np.asarray(row["traj_gt"], dtype=np.float32).reshape(-1, 2)
    band = (xyz[:, 2] > 0.2) & (xyz[:, 2] < 1.5)
    ax.scatter(xyz[:, 0], xyz[:, 1], s=0.3, c="#cccccc")
    ax.scatter(xyz[band, 0], xyz[band, 1], s=0.6, c="#444444")
    ax.plot(*np.vstack([[0, 0], gt]).T, color="tab:blue", lw=2, label="A* label")
    if row["traj_expert"] is not None:
        ex = np.asarray(row["traj_expert"], dtype=np.float32).reshape(-1, 2)
        ax.plot(*np.vstack([[0, 0], ex]).T, color="tab:orange", lw=1, label="expert")
    ax.plot(*row["goal_local"], "*", color="tab:red", ms=9)
    span = max(5.0, float(np.abs(gt).max()) + 3.0)
    ax.set_xlim(-3, span)
    ax.set_ylim(-span / 2, span / 2)
    ax.set_aspect("equal")
    ax.set_title(row["sample_id"], fontsize=8)
axes[0, 0].legend(fontsize=7)
fig.tight_layout()

# %% [markdown]
# ## Challenge statistics
#
# The four criteria of DESIGN §5 over the test split, with the thresholds of
# `params.yaml: challenge` (a sample is in the challenge subset if any holds).

# %%
params = yaml.safe_load(PARAMS.read_text()) if PARAMS.is_file() else {}
thr = {"width_m": 2.0, "clutter": 0.15, "expert_jerk": 5.0, "length_ratio": 1.5}
thr.update({k: v for k, v in (params.get("challenge") or {}).items() if k in thr})
source = frames.get("test", frames[SPLITS[0]])
fig, axes = plt.subplots(1, 4, figsize=(14, 3))
for ax, (col, t) in zip(axes, thr.items()):
    values = source[col].drop_nulls().to_numpy()
    if values.size:
        ax.hist(values, bins=30, color="#5b2a86", alpha=0.8)
    ax.axvline(t, color="tab:red", ls="--", label=f"threshold {t}")
    ax.set_title(f"{col} (n = {values.size})", fontsize=9)
    ax.legend(fontsize=7)
fig.tight_layout()

# %%
crit = source.select(
    (pl.col("width_m") < thr["width_m"]).alias("narrow"),
    (pl.col("clutter") > thr["clutter"]).alias("cluttered"),
    (pl.col("expert_jerk") > thr["expert_jerk"]).alias("aggressive"),
    (pl.col("length_ratio") > thr["length_ratio"]).alias("detour"),
).fill_null(False)
summary = crit.sum().with_columns(pl.lit(source.height).alias("rows"))
summary
