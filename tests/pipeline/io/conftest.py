"""Fixtures of the io tests: the tiny drive written once per session in every format."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest
from io_bags import FORMATS, Drive, write_bag

if TYPE_CHECKING:
    from pathlib import Path


@pytest.fixture(scope="session")
def tiny_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny drive written once per session in every format."""
    drive = Drive()
    out: dict[str, Path] = {}
    for kind in FORMATS:
        root = tmp_path_factory.mktemp(kind)
        out[kind] = write_bag(kind, root, drive)
    return out


@pytest.fixture(scope="session")
def drive() -> Drive:
    return Drive()
