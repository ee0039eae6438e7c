"""Fixtures of the mining tests; the fabricated dataset comes from the tools tests' factory."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from types import ModuleType

_FACTORY = Path(__file__).resolve().parents[1] / "tools" / "dataset_factory.py"


def _load_factory() -> ModuleType:
    # the test folders are not packages, so the shared helper is loaded by path
    spec = importlib.util.spec_from_file_location("dataset_factory", _FACTORY)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


factory = _load_factory()


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """A fresh fabricated dataset (train 24 rows, test 30 rows, meta files)."""
    path: Path = factory.build_dataset(tmp_path / "dataset")
    return path
