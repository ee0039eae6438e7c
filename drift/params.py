"""Checks of the ``train``/``eval``/``plan`` sections of params.yaml, run by ``drift``'s
commands before anything is built (the per-key checks live in
:func:`pipeline.config.from_section`)."""

from __future__ import annotations

from typing import Any

from pipeline.config import Section, from_section
from pipeline.errors import ParamsError, UsageError


def check_train_section(section: dict[str, Any]) -> None:
    """Every key of ``train`` and of each of its presets is one TrainConfig reads, with a
    value of the right type.

    Raises:
        ParamsError: the first wrong key or value, by file and dotted name (exit 2).
    """
    from drift.train import TrainConfig

    where = str(getattr(section, "where", "train"))
    from_section(TrainConfig, Section(dict(section), where), other_keys=("presets",))
    presets = section.get("presets") or {}
    if not isinstance(presets, dict):
        raise ParamsError(f"{where}.presets: expected a mapping of preset names; fix the value")
    for name, values in presets.items():
        if not isinstance(values, dict):
            raise ParamsError(f"{where}.presets.{name}: expected a mapping; fix the value")
        from_section(TrainConfig, Section(dict(values), f"{where}.presets.{name}"))


def check_sampler(cfg: Any, where: str) -> None:
    """``cfg.sampler`` (an eval/plan config) is one the diffusion planners have."""
    from drift.diffusion import SAMPLERS

    if cfg.sampler not in SAMPLERS:
        raise ParamsError(
            f"{where}.sampler: expected one of {', '.join(SAMPLERS)}, got {cfg.sampler!r}; "
            "fix the value"
        )


def check_preset(section: dict[str, Any], preset: str | None) -> str:
    """The preset a run uses (``--preset`` or ``train.preset``); it must be defined."""
    from drift.train import PRESETS

    name = preset or str(section.get("preset", "quick"))
    defined = sorted({*(section.get("presets") or {}), *PRESETS})
    if name not in defined:
        raise UsageError(
            f"--preset {name}: no such preset; use one of {', '.join(defined)} "
            "(or define train.presets." + name + " in params.yaml)"
        )
    return name


def check_out_folder(out: Any, what: str) -> None:
    """``--out`` names a folder: refuse an existing file there."""
    from pathlib import Path

    if Path(out).exists() and not Path(out).is_dir():
        raise UsageError(f"{out}: is a file; --out names the {what} folder")


def check_out_file(out: Any, what: str) -> None:
    """``--out`` names a file: refuse an existing folder there."""
    from pathlib import Path

    if Path(out).is_dir():
        raise UsageError(f"{out}: is a folder; --out names the {what} file")


def check_split_has_rows(shards: Any, split: str) -> None:
    """A split to score holds at least one sample (DataError, exit 6, otherwise)."""
    from pathlib import Path

    import pyarrow.parquet as pq

    from drift.data import split_files
    from drift.errors import DataError

    files = split_files(Path(shards), split)
    if sum(pq.read_metadata(f).num_rows for f in files) == 0:
        hint = (
            "loosen the criteria of 'drift-data filter-challenge' (see its report)"
            if split == "challenge"
            else "rebuild the dataset with a longer drive or a smaller split.block_m"
        )
        raise DataError(f"{Path(shards) / split}: the {split} split holds no samples; {hint}")
