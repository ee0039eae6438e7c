"""drift eval on a split without samples: one line, not an internal error (issue 15)."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from typer.testing import CliRunner

from pipeline.errors import ExitCode

if TYPE_CHECKING:
    from pathlib import Path

    import pytest


def _one_error_line(stderr: str) -> str:
    """The one ``error:`` line of ``stderr``, which must be its last line and the only
    one (progress and ``params:`` lines may come before it), with no traceback."""
    lines = stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], lines
    assert "Traceback" not in stderr
    return errors[0]


def test_eval_of_an_empty_split_is_one_line_not_a_bug(tmp_path: Path, tiny_dataset: Path) -> None:
    import shutil

    import pyarrow.parquet as pq

    from drift.cli import app

    shards = tmp_path / "ds"
    shutil.copytree(tiny_dataset, shards)
    for f in (shards / "challenge").glob("*.parquet"):
        table = pq.read_table(f)
        pq.write_table(table.slice(0, 0), f)
    out = tmp_path / "m.json"
    result = CliRunner().invoke(
        app, ["eval", "line", str(shards), "--split", "challenge", "--out", str(out)]
    )
    assert result.exit_code == ExitCode.MISSING_DATA, result.output
    line = _one_error_line(result.stderr)
    assert "challenge: the challenge split holds no samples; loosen the criteria" in line


def test_a_corrupt_checkpoint_is_one_line_with_the_bad_format_code(
    tmp_path: Path, tiny_dataset: Path
) -> None:
    """model.pt (eval) and last.pt (train --resume) that are empty, truncated or random
    bytes: exit 4 and a line naming the file, never an internal error (issue 15)."""
    import dataclasses
    import os
    from pathlib import Path as P

    import yaml

    from drift.cli import app
    from drift.train import train, train_config

    root = P(__file__).resolve().parents[2]
    cfg = train_config(yaml.safe_load((root / "params.yaml").read_text())["train"], "quick")
    tiny = {"ssp": {"hidden": 16, "layers": 2, "max_nodes": 64, "env_dim": 32}}
    cfg = dataclasses.replace(
        cfg, max_steps=1, batch_size=8, val_samples=8, model={**cfg.model, **tiny}
    )
    run = tmp_path / "run"
    train(tiny_dataset, run, "bc", None, cfg)
    good = {n: (run / n).read_bytes() for n in ("model.pt", "last.pt")}
    for damage in (b"", good["model.pt"][: len(good["model.pt"]) // 2], os.urandom(3000)):
        for name, argv in (
            ("model.pt", ["eval", str(run), str(tiny_dataset), "--out", str(tmp_path / "m.json")]),
            ("last.pt", ["train", str(tiny_dataset), "--out", str(run), "--model", "bc",
                         "--resume", "--max-steps", "2"]),
        ):  # fmt: skip
            (run / name).write_bytes(damage)
            result = CliRunner().invoke(app, argv)
            (run / name).write_bytes(good[name])
            assert result.exit_code == ExitCode.BAD_FORMAT, (name, result.output)
            line = _one_error_line(result.stderr)
            assert line.startswith(f"error: {run / name}: not a readable torch checkpoint"), line


def test_steps_with_the_ddpm_sampler_say_they_are_ignored(tmp_path: Path) -> None:
    """``--sampler ddpm --steps 5`` used to run all T steps without a word (issue 15)."""
    import io
    from contextlib import redirect_stderr
    from pathlib import Path as P

    from drift.cli import Sampler, _sampler_config

    params = P(__file__).resolve().parents[2] / "params.yaml"
    buf = io.StringIO()
    # the stderr console writes to whatever sys.stderr is at print time
    with redirect_stderr(buf):
        cfg = _sampler_config("eval", params, Sampler.ddpm, 5, None, None)
    assert cfg.sampler == "ddpm" and cfg.steps is None
    assert "--steps 5 is ignored with the ddpm sampler" in buf.getvalue()
    cfg = _sampler_config("eval", params, Sampler.ddim, 5, None, None)
    assert cfg.steps == 5


def test_eval_without_out_writes_next_to_its_input(
    tmp_path: Path, tiny_dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``drift eval`` without ``--out`` used to drop metrics.json, per_sample.parquet and
    trajectories.png into the current folder (issue 15); they go under the run now."""
    from drift.cli import app

    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["eval", "line", str(tiny_dataset), "--split", "test"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "runs" / "line" / "eval_test" / "metrics.json").is_file()
    # no params.yaml here: the shipped one is read, and the command says so (issue 15)
    assert "params: no params.yaml here; read the shipped defaults" in result.stderr
    assert not (tmp_path / "metrics.json").exists()
    result = CliRunner().invoke(
        app, ["eval", "line", str(tiny_dataset), "--split", "test", "--refine"]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "runs" / "line" / "eval_test_refined" / "per_sample.parquet").is_file()


def _one_epoch_params(tmp_path: Path) -> Path:
    """The shipped params with a quick preset of one epoch and a small encoder."""
    from pathlib import Path as P

    import yaml

    params = yaml.safe_load((P(__file__).resolve().parents[2] / "params.yaml").read_text())
    quick = params["train"]["presets"]["quick"]
    quick.update(epochs=1, stage1_epochs=1, batch_size=8, val_samples=8, val_every=1000)
    quick["model"]["ssp"].update(hidden=16, layers=2, max_nodes=64, env_dim=32)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def test_a_max_steps_cap_that_does_not_bind_says_so(tmp_path: Path, tiny_dataset: Path) -> None:
    """``--max-steps 20`` used to train 15 steps without a word when the epochs ran out
    first (issue 15): the run says how many it trained and what to raise."""
    from drift.cli import app

    path = _one_epoch_params(tmp_path)
    argv = ["train", str(tiny_dataset), "--model", "bc", "--params", str(path)]
    result = CliRunner().invoke(app, [*argv, "--out", str(tmp_path / "a"), "--max-steps", "50"])
    assert result.exit_code == 0, result.output
    steps = json.loads((tmp_path / "a" / "train_summary.json").read_text())["steps"]
    assert 0 < steps < 50
    said = " ".join(result.stderr.split())
    assert f"--max-steps 50: trained {steps} steps, all that the preset's epochs (1) hold" in said
    # a cap that binds says nothing
    result = CliRunner().invoke(app, [*argv, "--out", str(tmp_path / "b"), "--max-steps", "2"])
    assert result.exit_code == 0, result.output
    assert "--max-steps" not in result.stderr


def test_another_run_in_the_out_folder_needs_force(tmp_path: Path, tiny_dataset: Path) -> None:
    """`train --out` on an existing run replaced model.pt and kept the old eval_* beside it
    (issue 15): another model or config is refused, and --force replaces the run whole."""
    from drift.cli import app

    path = _one_epoch_params(tmp_path)
    run = tmp_path / "run"
    argv = ["train", str(tiny_dataset), "--out", str(run), "--params", str(path)]
    assert CliRunner().invoke(app, [*argv, "--model", "bc", "--max-steps", "2"]).exit_code == 0
    (run / "eval_test").mkdir()
    (run / "eval_test" / "metrics.json").write_text("{}")
    (run / "notes.txt").write_text("mine")
    # the same run again goes ahead (a plain re-run, or one after a kill)
    assert CliRunner().invoke(app, [*argv, "--model", "bc", "--max-steps", "2"]).exit_code == 0
    assert (run / "eval_test" / "metrics.json").is_file()
    weights = (run / "model.pt").read_bytes()
    # another model, or another step budget: refused, nothing touched
    for other in (["--model", "dtg", "--max-steps", "2"], ["--model", "bc", "--max-steps", "3"]):
        result = CliRunner().invoke(app, [*argv, *other])
        assert result.exit_code == ExitCode.USAGE, result.output
        line = result.stderr.strip().splitlines()[-1]
        assert line.startswith(f"error: {run}: holds another run (")
        assert "pass --force to replace it" in line
        assert (run / "model.pt").read_bytes() == weights
    # --force replaces it whole: the old eval_* goes, the user's own file stays
    result = CliRunner().invoke(app, [*argv, "--model", "dtg", "--max-steps", "2", "--force"])
    assert result.exit_code == 0, result.output
    assert not (run / "eval_test").exists() and (run / "notes.txt").read_text() == "mine"
    assert json.loads((run / "config.json").read_text())["model"] == "dtg"
