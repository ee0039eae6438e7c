"""Fixtures of the labelling tests (the world builder lives in label_world.py)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

os.environ.setdefault("DRIFT_NO_PROGRESS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
