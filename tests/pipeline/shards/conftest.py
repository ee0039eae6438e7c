"""Fixtures of the shard tests: reuse the labelling tests' hand-built corridor bag."""

from __future__ import annotations

import sys
from pathlib import Path

# the hand-built corridor bag lives beside the labelling tests (folders are not packages)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "labelling"))

import os

os.environ.setdefault("DRIFT_NO_PROGRESS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
