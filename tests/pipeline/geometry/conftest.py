"""Fixtures of the geometry tests (helpers live in scene_factory.py)."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import pytest
from scene_factory import make_extract_folder

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

os.environ.setdefault("DRIFT_NO_PROGRESS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def extract_factory(tmp_path: Path) -> Callable[..., Path]:
    """``make_extract_folder`` writing under ``tmp_path / "extract"``."""

    def make(*args: Any, **kwargs: Any) -> Path:
        return make_extract_folder(tmp_path / "extract", *args, **kwargs)

    return make
