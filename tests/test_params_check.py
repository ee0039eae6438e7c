"""params.yaml is checked when it is read: unknown sections and keys, wrong types (issue 15)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from drift.evaluate import EvalConfig
from drift.extract_samples import ExtractSampleConfig
from drift.metrics import MetricsConfig
from drift.params import check_sampler, check_train_section
from drift.report import ReportConfig
from drift.train import train_config
from pipeline.config import from_section, load_params
from pipeline.errors import ExitCode, ParamsError
from pipeline.geometry.register import RegisterConfig
from pipeline.grids.mapping import MapConfig
from pipeline.io.extract import ExtractConfig
from pipeline.labelling.config import LabelConfig, SplitConfig
from pipeline.mining.metrics import ChallengeThresholds
from pipeline.shards.config import ShardConfig
from pipeline.sim.config import SimConfig

ROOT = Path(__file__).resolve().parents[1]

#: the reader of each section, as the commands call them, and the keys another reader takes
OTHER_KEYS = {"simulate": ("out",)}
READERS: dict[str, Any] = {
    "simulate": SimConfig,
    "extract": ExtractConfig,
    "register": RegisterConfig,
    "map": MapConfig,
    "label": LabelConfig,
    "split": SplitConfig,
    "shard": ShardConfig,
    "challenge": ChallengeThresholds,
    "metrics": MetricsConfig,
    "eval": EvalConfig,
    "report": ReportConfig,
}


def _write(tmp_path: Path, edit: Any) -> Path:
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    edit(params)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def _problem(path: Path, reader: str) -> str:
    params = load_params(path)
    with pytest.raises(ParamsError) as err:
        if reader == "train":
            check_train_section(params["train"])
        else:
            from_section(READERS[reader], params[reader], other_keys=OTHER_KEYS.get(reader, ()))
    return str(err.value)


def test_the_shipped_params_pass_every_reader() -> None:
    params = load_params(ROOT / "params.yaml")
    for name, cls in READERS.items():
        from_section(cls, params[name], other_keys=OTHER_KEYS.get(name, ()))
    from_section(EvalConfig, params["plan"], other_keys=("extract",))
    from_section(ExtractSampleConfig, params["plan"]["extract"])
    check_train_section(params["train"])
    for preset in params["train"]["presets"]:
        train_config(params["train"], preset)
    for name in ("eval", "plan"):
        check_sampler(from_section(EvalConfig, params[name], other_keys=("extract",)), name)


@pytest.mark.parametrize(
    ("edit", "reader", "message"),
    [
        (
            lambda p: p["register"].update(voxl_m=0.2),
            "register",
            "register.voxl_m: unknown key; did you mean voxel_m?",
        ),
        (
            lambda p: p["label"].update(goals_per_anchr=2),
            "label",
            "label.goals_per_anchr: unknown key; did you mean goals_per_anchor?",
        ),
        (
            lambda p: p["train"]["presets"]["quick"].update(batchsize=8),
            "train",
            "train.presets.quick.batchsize: unknown key; did you mean batch_size?",
        ),
        (
            lambda p: p["map"].update(resolution_m="fine"),
            "map",
            "map.resolution_m: expected a number, got 'fine'",
        ),
        (
            lambda p: p["train"]["presets"]["quick"].update(lr="fast"),
            "train",
            "train.presets.quick.lr: expected a number, got 'fast'",
        ),
        (
            lambda p: p["train"]["data"].update(max_point=10),
            "train",
            "train.data.max_point: unknown key; did you mean max_points?",
        ),
        (
            lambda p: p["eval"]["refinement"].update(offsets_m=["left"]),
            "eval",
            "eval.refinement.offsets_m: expected a list of a number, got ['left']",
        ),
        (
            lambda p: p["split"].update(ensure_both="yes"),
            "split",
            "split.ensure_both: expected true or false, got 'yes'",
        ),
    ],
)
def test_a_wrong_key_or_value_names_the_file_and_the_dotted_key(
    tmp_path: Path, edit: Any, reader: str, message: str
) -> None:
    path = _write(tmp_path, edit)
    assert _problem(path, reader) == f"{path}: {message}" + (
        "; fix the value" if "expected" in message else ""
    )


def test_an_unknown_section_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path, lambda p: p.update(extrct=p["extract"]))
    with pytest.raises(ParamsError, match=r"extrct: unknown section; did you mean extract\?"):
        load_params(path)


def test_the_cli_exits_2_with_one_line(tmp_path: Path) -> None:
    from pipeline.cli import app

    path = _write(tmp_path, lambda p: p["register"].update(voxl_m=0.2))
    extract = tmp_path / "extract"
    extract.mkdir()
    result = CliRunner().invoke(
        app, ["register", str(extract), "--out", str(tmp_path / "reg"), "--params", str(path)]
    )
    assert result.exit_code == ExitCode.USAGE == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "register.voxl_m: unknown key; did you mean voxel_m?" in lines[0]
    assert "Traceback" not in result.output


def test_drift_eval_refuses_an_unknown_sampler(tmp_path: Path) -> None:
    from drift.cli import app

    path = _write(tmp_path, lambda p: p["eval"].update(sampler="ddmi"))
    result = CliRunner().invoke(
        app,
        ["eval", "line", str(tmp_path), "--out", str(tmp_path / "m.json"), "--params", str(path)],
    )
    assert result.exit_code == 2, result.output
    assert f"{path}: eval.sampler: expected one of ddpm, ddim, got 'ddmi'" in result.stderr


def test_drift_train_refuses_a_misspelt_preset_key(tmp_path: Path) -> None:
    from drift.cli import app

    path = _write(tmp_path, lambda p: p["train"]["presets"]["quick"].update(batchsize=8))
    shards = tmp_path / "shards"
    shards.mkdir()
    result = CliRunner().invoke(
        app, ["train", str(shards), "--out", str(tmp_path / "run"), "--params", str(path)]
    )
    assert result.exit_code == 2, result.output
    assert "train.presets.quick.batchsize: unknown key; did you mean batch_size?" in result.stderr


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (
            ["train", "{shards}", "--out", "{tmp}/run", "--model", "bc", "--ablate", "gnn"],
            2,
            "--ablate gnn: only DRIFT has ablations",
        ),
        (
            ["train", "{shards}", "--out", "{file}"],
            2,
            "{file}: is a file; --out names the run folder",
        ),
        (
            ["train", "{shards}", "--out", "{tmp}/run", "--resume"],
            3,
            "{tmp}/run/last.pt: nothing to resume from; run without --resume first",
        ),
        (
            ["train", "{shards}", "--out", "{tmp}/run", "--preset", "fast"],
            2,
            "--preset fast: no such preset; use one of long, paper, quick",
        ),
        (
            ["train", "{shards}", "--out", "{tmp}/run", "--params", "{tmp}"],
            2,
            "{tmp}: is a folder; pass the params.yaml file itself",
        ),
        (
            ["eval", "line", "{shards}", "--out", "{tmp}"],
            2,
            "{tmp}: is a folder; --out names the metrics.json file",
        ),
        (["plan", "{tmp}", "--out", "{tmp}"], 2, "{tmp}: is a folder; --out names the .mcap file"),
    ],
)
def test_user_mistakes_get_one_line_and_their_code(
    tmp_path: Path, args: list[str], code: int, message: str
) -> None:
    from drift.cli import app

    shards = tmp_path / "shards"
    shards.mkdir()
    file = tmp_path / "a_file"
    file.write_text("x")
    names = {"tmp": str(tmp_path), "shards": str(shards), "file": str(file)}
    argv = [a.format(**names) for a in args]
    if "--params" not in argv:
        argv += ["--params", str(ROOT / "params.yaml")]
    result = CliRunner().invoke(app, argv)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == code, result.output
    assert len(lines) == 1 and message.format(**names) in lines[0], lines
    assert "internal error" not in result.stderr


@pytest.mark.parametrize("which", ["pipeline", "drift"])
def test_version_prints_and_exits_0(which: str) -> None:
    import importlib

    from pipeline import __version__

    app = importlib.import_module(f"{which}.cli").app
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout.strip() == __version__


def test_without_a_params_file_the_shipped_one_gives_the_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Run outside the project folder, a command used the dataclasses' defaults, which
    were not the shipped params (train: 40 epochs, lr 0.001; simulate: 4 formats)."""
    import pipeline.config as config

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(config, "_announced", set())
    shipped = load_params(ROOT / "params.yaml")
    params = load_params(None)
    assert params == shipped
    assert train_config(params["train"], None) == train_config(shipped["train"], None)
    assert from_section(SimConfig, params["simulate"], other_keys=("out",)).formats == ("mcap",)
    err = capsys.readouterr().err
    assert err.count("read the shipped defaults") == 1
    load_params(None)  # said once per process, not once per section read
    assert "shipped" not in capsys.readouterr().err
    # a package without its params.yaml says that every key is at its built-in default
    monkeypatch.setattr(config, "SHIPPED_PARAMS", tmp_path / "nowhere.yaml")
    assert load_params(None) == {}
    assert "every key at its built-in default" in capsys.readouterr().err
