"""Typed per-stage configuration loaded from a section of params.yaml."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pipeline.errors import BagFormatError, InputNotFoundError

T = TypeVar("T")

DEFAULT_PARAMS = Path("params.yaml")


def load_params(path: Path | None = None) -> dict[str, Any]:
    """Read params.yaml; a missing default file gives an empty mapping (all defaults)."""
    p = Path(path) if path is not None else DEFAULT_PARAMS
    if not p.exists():
        if path is not None:
            raise InputNotFoundError(f"{p}: params file not found; pass an existing --params file")
        return {}
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as err:
        raise BagFormatError(f"{p}: not valid YAML ({err}); fix the file") from err
    if not isinstance(data, dict):
        raise BagFormatError(f"{p}: expected a mapping of sections at the top level")
    return data


def from_section(cls: type[T], section: dict[str, Any] | None, **overrides: Any) -> T:
    """Build dataclass ``cls`` from a params section, ignoring unknown keys.

    Nested dataclass fields are built recursively. ``overrides`` whose value is
    None are ignored, so CLI flags left unset keep the params value.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    section = dict(section or {})
    section.update({k: v for k, v in overrides.items() if v is not None})
    kwargs: dict[str, Any] = {}
    hints = {f.name: f for f in dataclasses.fields(cls)}
    for name, field in hints.items():
        if name not in section:
            continue
        value = section[name]
        ftype = field.type
        sub = _resolve_dataclass(cls, ftype)
        if sub is not None and isinstance(value, dict):
            value = from_section(sub, value)
        kwargs[name] = value
    return cls(**kwargs)


def _resolve_dataclass(owner: type, ftype: Any) -> type | None:
    if isinstance(ftype, str):
        import sys

        module = sys.modules[owner.__module__]
        ftype = getattr(module, ftype, None)
    if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
        return ftype
    return None


def section(name: str, path: Path | None = None) -> dict[str, Any]:
    """One section of params.yaml (empty when absent)."""
    value = load_params(path).get(name, {})
    return value if isinstance(value, dict) else {}


def as_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)
