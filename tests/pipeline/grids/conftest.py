"""Fixtures of the grid tests: reuse the geometry tests' scene and extract helpers."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

# the shared helpers live beside the geometry tests (test folders are not packages)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

from scene_factory import make_extract_folder

if TYPE_CHECKING:
    from collections.abc import Callable

os.environ.setdefault("DRIFT_NO_PROGRESS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def extract_factory(tmp_path: Path) -> Callable[..., Path]:
    """``make_extract_folder`` writing under ``tmp_path / "extract"``."""

    def make(*args: Any, **kwargs: Any) -> Path:
        return make_extract_folder(tmp_path / "extract", *args, **kwargs)

    return make
