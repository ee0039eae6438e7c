"""Fixtures of the dataset-tool tests: a fabricated dataset in tmp_path."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest
from dataset_factory import build_dataset

if TYPE_CHECKING:
    from pathlib import Path


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """A fresh fabricated dataset (train 24 rows, test 30 rows, meta files)."""
    return build_dataset(tmp_path / "dataset")
