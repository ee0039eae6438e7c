"""Planner names → classes, and checkpoints → planners.

Classes are imported lazily so one missing optional model never breaks the others.
Every planner class has ``from_config(config, stats)`` and ``config()``.

A checkpoint folder holds:

- ``model.pt``: ``torch.save`` of a tensors-only state dict (loaded with
  ``weights_only=True``; no pickled code);
- ``config.json``: ``{"model", "ablate", "model_config", "train_config", ...}``;
- ``stats.json``: the dataset stats the normalizer was built from.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from drift.errors import CheckpointError, CorruptCheckpointError, DataNotFoundError

if TYPE_CHECKING:
    from drift.models.base import Planner

PLANNERS: dict[str, str] = {
    "drift": "drift.models.drift:DriftPlanner",
    "bc": "drift.models.bc:BCPlanner",
    "cvae": "drift.models.cvae:CVAEPlanner",
    "s2tnet": "drift.models.s2tnet:S2TNetPlanner",
    "dtg": "drift.models.dtg:DTGPlanner",
}
WEIGHTS_FILE = "model.pt"
CONFIG_FILE = "config.json"
STATS_FILE = "stats.json"


def planner_class(name: str) -> type[Planner]:
    """The class registered under ``name``."""
    if name not in PLANNERS:
        raise ValueError(f"unknown model '{name}'; use one of {', '.join(PLANNERS)}")
    module, cls = PLANNERS[name].split(":")
    try:
        mod = importlib.import_module(module)
    except ImportError as err:
        raise CheckpointError(
            f"model '{name}' needs module {module}, which is not available ({err})"
        ) from err
    found: type[Planner] = getattr(mod, cls)
    return found


def build_planner(
    name: str, ablate: str | None, config: dict[str, Any], stats: dict[str, Any]
) -> Planner:
    """A fresh planner ``name`` (with ablation ``ablate``, DRIFT only) from its config."""
    if ablate is not None and name != "drift":
        raise ValueError(f"--ablate applies to drift only, not to '{name}'")
    cfg = dict(config)
    if name == "drift":
        cfg["ablate"] = ablate
    return planner_class(name).from_config(cfg, stats)  # type: ignore[attr-defined,no-any-return]


def save_checkpoint(
    folder: Path, planner: Planner, meta: dict[str, Any], stats: dict[str, Any]
) -> None:
    """Write ``model.pt`` + ``config.json`` + ``stats.json`` atomically into ``folder``."""
    from pipeline.atomic import write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in planner.state_dict().items()}
    write_weights(state, folder / WEIGHTS_FILE)
    write_json(folder / CONFIG_FILE, {**meta, "model_config": planner.config()})
    write_json(folder / STATS_FILE, stats)


def read_checkpoint_meta(folder: Path) -> dict[str, Any]:
    """``config.json`` of a checkpoint folder."""
    path = Path(folder) / CONFIG_FILE
    if not path.is_file():
        raise DataNotFoundError(
            f"{path}: not a checkpoint folder (no config.json); pass runs/NAME from 'drift train'"
        )
    try:
        meta: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path}: not valid JSON ({err}); re-run 'drift train'") from err
    return meta


def write_weights(obj: Any, path: Path) -> None:
    """``torch.save`` of ``obj`` to ``path``, atomically and byte-reproducibly: through a
    file handle, so the archive's root folder is torch's fixed name and not the temp
    file's (a random name there made every save differ)."""
    from pipeline.atomic import atomic_path

    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as fh:
        torch.save(obj, fh)


def read_weights(path: Path, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load`` of a checkpoint file (weights only), or one clear error when the file
    is empty, truncated or not a torch checkpoint at all."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as err:  # a corrupt pickle can fail in any way; none is a bug here
        what = str(err).strip().splitlines()[0][:120] if str(err).strip() else type(err).__name__
        raise CorruptCheckpointError(
            f"{path}: not a readable torch checkpoint (empty, truncated or corrupt: {what}); "
            "re-run 'drift train' (with --resume if its last.pt is intact)"
        ) from None


def planner_from_checkpoint(
    folder: Path, map_location: str | torch.device = "cpu"
) -> tuple[Planner, dict[str, Any]]:
    """Rebuild a planner from a checkpoint folder; returns it (eval mode) and its meta."""
    folder = Path(folder)
    meta = read_checkpoint_meta(folder)
    weights = folder / WEIGHTS_FILE
    stats_path = folder / STATS_FILE
    for p in (weights, stats_path):
        if not p.is_file():
            raise DataNotFoundError(f"{p}: missing from the checkpoint; re-run 'drift train'")
    stats = json.loads(stats_path.read_text())
    try:
        name = meta["model"]
        planner = planner_class(name).from_config(meta["model_config"], stats)  # type: ignore[attr-defined]
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{folder}: config.json does not describe a model ({err})") from err
    state = read_weights(weights, map_location)
    try:
        planner.load_state_dict(state)
    except (RuntimeError, OSError) as err:
        raise CheckpointError(
            f"{weights}: weights do not match the model in config.json ({err}); re-train"
        ) from err
    planner.to(map_location)
    planner.eval()
    return planner, meta
