from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

from pipeline.geometry.register import RegisterConfig
from pipeline.grids.mapping import MapConfig

PARAMS = Path(__file__).resolve().parents[3] / "params.yaml"


def test_params_sections_name_only_known_knobs() -> None:
    params = yaml.safe_load(PARAMS.read_text())
    for name, cls in (("register", RegisterConfig), ("map", MapConfig)):
        fields = {f.name for f in dataclasses.fields(cls)}
        section = params[name]
        # from_section ignores unknown keys, so a typo would silently keep a default
        assert set(section) <= fields, (name, set(section) - fields)
