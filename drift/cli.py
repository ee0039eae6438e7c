"""The ``drift`` command line: train, evaluate, plan and report."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Any

import typer

from drift.report import register as register_report
from pipeline.cliutil import ADDRESS_OPTION, EXECUTOR_OPTION, handle_errors, version_option, warn
from pipeline.config import DEFAULT_PARAMS
from pipeline.config import section as params_section

app = typer.Typer(
    name="drift",
    help="Train and evaluate DRIFT, its baselines and ablations on a shards directory.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    version: bool = version_option(),
) -> None:
    """Train and evaluate DRIFT, its baselines and ablations on a shards directory."""


class Model(StrEnum):
    drift = "drift"
    bc = "bc"
    cvae = "cvae"
    s2tnet = "s2tnet"
    dtg = "dtg"


class Ablation(StrEnum):
    gnn = "gnn"
    gtgru = "gtgru"
    attention = "attention"


class Device(StrEnum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


class Split(StrEnum):
    test = "test"
    challenge = "challenge"
    train = "train"


class Sampler(StrEnum):
    ddim = "ddim"
    ddpm = "ddpm"


PARAMS_OPT = typer.Option(
    DEFAULT_PARAMS, "--params", help="params.yaml to read the stage's section from."
)


def _section(name: str, params: Path) -> dict[str, Any]:
    # the default file may be absent (all defaults); an explicit one must exist
    missing_default = params == DEFAULT_PARAMS and not params.exists()
    return params_section(name, None if missing_default else params)


def _sampler_config(
    name: str,
    params: Path,
    sampler: Sampler | None,
    steps: int | None,
    seed: int | None,
    device: Device | None,
) -> Any:
    """The ``eval``/``plan`` section with CLI overrides; ``--sampler ddpm`` alone runs all T."""
    from drift.evaluate import EvalConfig
    from pipeline.config import from_section

    sec = _section(name, params)
    cfg = from_section(
        EvalConfig,
        sec,
        # plan.extract is ExtractSampleConfig's (plan_cmd)
        other_keys=("extract",) if name == "plan" else (),
        sampler=sampler.value if sampler else None,
        steps=steps,
        seed=seed,
        device=device.value if device else None,
    )
    if sampler == Sampler.ddpm and steps is None:
        cfg.steps = None
    if cfg.sampler == "ddpm" and steps is not None:
        # DDPM visits every one of the model's T steps; only DDIM skips
        warn(f"--steps {steps} is ignored with the ddpm sampler (it runs all T steps); use "
             "--sampler ddim to sample in fewer steps")  # fmt: skip
        cfg.steps = None
    from drift.params import check_sampler

    check_sampler(cfg, str(getattr(sec, "where", name)))
    return cfg


def _metrics_cfg(params: Path) -> Any:
    from drift.metrics import MetricsConfig
    from pipeline.config import from_section

    return from_section(MetricsConfig, _section("metrics", params))


def _replace_other_run(
    out: Path, model: str, ablate: str | None, cfg: Any, mcfg: Any, shards: Path, force: bool
) -> None:
    """A run folder holding another model's or config's run is replaced only with
    ``force``, and then whole (checkpoints, logs and its eval_* folders), so that it never
    mixes two runs. The same run again (a re-run, or after a kill) goes ahead."""
    import dataclasses
    import shutil

    from drift.models.registry import CONFIG_FILE
    from pipeline.errors import UsageError

    try:
        old = json.loads((out / CONFIG_FILE).read_text())
    except (OSError, ValueError):
        return
    new = json.loads(
        json.dumps(
            {
                "model": model,
                "ablate": ablate,
                "train_config": dataclasses.asdict(cfg),
                "metrics_config": dataclasses.asdict(mcfg),
                "shards": str(shards),
            }
        )
    )
    changed = [k for k in new if old.get(k) != new[k]]
    if not changed:
        return
    if not force:
        raise UsageError(
            f"{out}: holds another run ({', '.join(changed)} differ); pass --force to replace "
            "it (its eval_* folders go too), --resume to continue it, or another --out"
        )
    names = {"model.pt", "config.json", "stats.json", "last.pt", "train_summary.json", "dvclive"}
    for path in sorted(out.iterdir()):  # what `drift train` and `drift eval` write, no more
        if path.name in names or (path.is_dir() and path.name.startswith("eval_")):
            shutil.rmtree(path) if path.is_dir() else path.unlink()


@handle_errors
def train_cmd(
    shards: Path = typer.Argument(..., help="Shards directory (train/, meta/stats.json)."),
    out: Path = typer.Option(..., "--out", help="Run folder, e.g. runs/drift."),
    model: Model = typer.Option(Model.drift, "--model", help="Planner to train."),
    ablate: Ablation | None = typer.Option(None, "--ablate", help="DRIFT ablation."),
    preset: str | None = typer.Option(
        None,
        "--preset",
        help="A preset defined under train.presets (quick, long, paper; default: train.preset).",
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/last.pt."),
    force: bool = typer.Option(
        False,
        "--force",
        help="Replace a run of another model or config in OUT (its eval_* folders go too).",
    ),
    max_steps: int | None = typer.Option(
        None, "--max-steps", min=1, help="Cap on optimizer steps."
    ),
    device: Device | None = typer.Option(
        None, "--device", help="cpu, cuda or auto (default: train.device)."
    ),
    nproc: int = typer.Option(
        1,
        "--nproc",
        min=1,
        help="Data-parallel processes (torch DDP: gloo on CPU, nccl on CUDA) sharing the "
        "same global batch; under torchrun, leave it at 1.",
    ),
    params: Path = PARAMS_OPT,
) -> None:
    """Train a planner on SHARDS; writes a checkpoint folder and dvclive logs to OUT."""
    from drift.params import check_out_folder, check_preset, check_train_section
    from drift.train import train, train_config
    from pipeline.errors import InputNotFoundError, UsageError

    if ablate is not None and model != Model.drift:
        raise UsageError(
            f"--ablate {ablate.value}: only DRIFT has ablations; drop --ablate or use --model drift"
        )
    check_out_folder(out, "run")
    if resume and not (out / "last.pt").is_file():
        raise InputNotFoundError(
            f"{out / 'last.pt'}: nothing to resume from; run without --resume first"
        )
    section = _section("train", params)
    check_train_section(section)
    cfg = train_config(
        section,
        check_preset(section, preset),
        max_steps=max_steps,
        device=device.value if device else None,
    )
    mcfg = _metrics_cfg(params)
    if not resume:
        _replace_other_run(
            out, model.value, ablate.value if ablate else None, cfg, mcfg, shards, force
        )
    summary = train(
        shards,
        out,
        model.value,
        ablate.value if ablate else None,
        cfg,
        mcfg,
        resume,
        nproc=nproc,
    )
    if max_steps is not None and summary.get("steps", max_steps) < max_steps:
        # the cap did not bind: the preset's epochs ran out first
        warn(
            f"--max-steps {max_steps}: trained {summary['steps']} steps, all that the preset's "
            f"epochs ({cfg.epochs}) hold; raise train.presets.<preset>.epochs to train longer"
        )
    typer.echo(json.dumps(summary, sort_keys=True))


@handle_errors
def eval_cmd(
    ckpt: Path = typer.Argument(
        ...,
        help="Checkpoint folder written by 'drift train', or 'line' for the straight line "
        "to the goal (a reference, nothing trained).",
    ),
    shards: Path = typer.Argument(..., help="Shards directory."),
    split: Split = typer.Option(Split.test, "--split", help="Split to score."),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="metrics.json path; per_sample.parquet and trajectories.png go beside it "
        "(default: CKPT/eval_SPLIT[_refined][_shuffled]/metrics.json, runs/line/... for line).",
    ),
    sampler: Sampler | None = typer.Option(
        None, "--sampler", help="ddim or ddpm (default: eval.sampler)."
    ),
    steps: int | None = typer.Option(
        None, "--steps", min=1, help="Sampler steps (DDIM; ddpm runs all T and ignores it)."
    ),
    seed: int | None = typer.Option(None, "--seed", help="Sampler seed."),
    device: Device | None = typer.Option(None, "--device", help="cpu, cuda or auto."),
    shuffle_scenes: bool = typer.Option(
        False,
        "--shuffle-scenes",
        help="Plan every sample with another anchor's cloud (scored against its own): "
        "how much of the score comes from reading the scene.",
    ),
    refine: bool = typer.Option(
        False,
        "--refine",
        help="Bend every plan away from the planner's own obstacle points "
        "(eval.refinement; not in the paper, scored as its own row).",
    ),
    challenge_out: Path | None = typer.Option(
        None,
        "--challenge-out",
        help="With --split test: also score the challenge subset (SHARDS/challenge, whose "
        "samples are test samples) from the same plans, into this metrics.json.",
    ),
    params: Path = PARAMS_OPT,
) -> None:
    """Score a checkpoint on a split; prints the metrics as JSON on stdout."""
    from drift.evaluate import evaluate
    from drift.params import check_out_file, check_split_has_rows
    from pipeline.errors import UsageError

    if out is None:  # next to its input: the run folder, not the current one
        folder = f"eval_{split.value}" + ("_refined" if refine else "")
        folder += "_shuffled" if shuffle_scenes else ""
        out = (Path("runs") / "line" if str(ckpt) == "line" else ckpt) / folder / "metrics.json"
    check_out_file(out, "metrics.json")
    cfg = _sampler_config("eval", params, sampler, steps, seed, device)
    check_split_has_rows(shards, split.value)
    if shuffle_scenes:
        cfg.shuffle_scenes = True
    if refine:
        cfg.refine = True
    subsets: list[tuple[str, Path]] = []
    if challenge_out is not None:
        if split is not Split.test:
            raise UsageError(
                f"--challenge-out: the challenge subset is scored from test's plans, not "
                f"{split.value}'s; add --split test"
            )
        check_out_file(challenge_out, "metrics.json")
        if challenge_out.resolve().parent == Path(out).resolve().parent:
            raise UsageError(
                f"--challenge-out {challenge_out}: the same folder as --out; each split needs "
                "its own (per_sample.parquet and trajectories.png go beside metrics.json)"
            )
        subsets.append(("challenge", challenge_out))
    result = evaluate(ckpt, shards, split.value, out, cfg, _metrics_cfg(params), subsets)
    typer.echo(json.dumps(result, sort_keys=True))


@handle_errors
def plan_cmd(
    ckpt: Path = typer.Argument(..., help="Checkpoint folder written by 'drift train'."),
    dataset: Path | None = typer.Option(
        None, "--dataset", help="Shards directory holding the samples."
    ),
    samples: str = typer.Option(
        "", "--samples", help="Comma-separated sample ids (with --dataset)."
    ),
    extract: list[Path] = typer.Option(
        [], "--extract", help="extract/<bag_id>/ folder(s): plan their anchors instead."
    ),
    max_anchors: int | None = typer.Option(
        None, "--max-anchors", min=1, help="Anchors per extract folder."
    ),
    out: Path = typer.Option(Path("plans.mcap"), "--out", help="The .mcap to write."),
    png: Path | None = typer.Option(None, "--png", help="Also draw the plans into this PNG."),
    sampler: Sampler | None = typer.Option(
        None, "--sampler", help="ddim or ddpm (default: plan.sampler)."
    ),
    steps: int | None = typer.Option(
        None, "--steps", min=1, help="Sampler steps (DDIM; ddpm runs all T and ignores it)."
    ),
    seed: int | None = typer.Option(None, "--seed", help="Sampler seed."),
    device: Device | None = typer.Option(None, "--device", help="cpu, cuda or auto."),
    refine: bool = typer.Option(
        False,
        "--refine",
        help="Bend each plan away from the sample's own obstacle points (eval.refinement's "
        "settings; not in the paper).",
    ),
    params: Path = PARAMS_OPT,
) -> None:
    """Plan dataset samples or extract-folder anchors; writes cloud + plan + GT into an .mcap."""
    from drift.extract_samples import ExtractSampleConfig
    from drift.params import check_out_file
    from drift.plan import plan
    from pipeline.config import from_section

    check_out_file(out, ".mcap")
    if png is not None:
        check_out_file(png, "PNG")
    cfg = _sampler_config("plan", params, sampler, steps, seed, device)
    if refine:
        cfg.refine = True
        from drift.refine import RefineConfig

        cfg.refinement = from_section(RefineConfig, _section("eval", params).get("refinement"))
    ids = [s.strip() for s in samples.split(",") if s.strip()]
    ecfg = from_section(
        ExtractSampleConfig, _section("plan", params).get("extract"), max_anchors=max_anchors
    )
    anchors = plan(ckpt, dataset, ids, out, cfg, _metrics_cfg(params), png, extract, ecfg)
    typer.echo(json.dumps({"out": str(out), "anchors": len(anchors)}))


@handle_errors
def train_all_cmd(
    shards: Path = typer.Argument(..., help="Shards directory (as the train stage's)."),
    runs: Path = typer.Option(Path("runs"), "--runs", help="Folder of the rows' run folders."),
    row: list[str] = typer.Option(None, "--row", help="Only these rows (repeatable)."),
    dvc_yaml: Path = typer.Option(Path("dvc.yaml"), "--dvc-yaml", help="Where the rows are."),
    executor: str | None = EXECUTOR_OPTION,
    address: str | None = ADDRESS_OPTION,
    params: Path = PARAMS_OPT,
) -> None:
    """Train every row of dvc.yaml's train stage, side by side on Ray (one task per row,
    the preset's threads as its CPUs); then 'dvc commit train' and 'dvc repro'."""
    from drift.params import check_preset, check_train_section
    from drift.train import train_config
    from drift.train_all import dvc_rows, pick, train_row
    from pipeline.cliutil import info
    from pipeline.executor import Task, executor_config, run_tasks

    section = _section("train", params)
    check_train_section(section)
    cfg = train_config(section, check_preset(section, None))
    rows = pick(dvc_rows(dvc_yaml), row)
    cwd = str(Path.cwd())
    tasks = [
        Task(key, train_row, (str(shards), str(runs / key), argv, str(params), cwd),
             cpus=float(max(cfg.threads, 1)), memory_gb=2.0)
        for key, argv in rows.items()
    ]  # fmt: skip

    def done(task: Task, summary: dict[str, Any]) -> None:
        info(f"{task.key}: {summary.get('steps')} steps, {summary.get('samples_per_s')} samples/s")

    ex = executor_config(params if params.exists() else None, executor, address)
    run_tasks(tasks, ex, description="train-all", on_result=done)
    typer.echo(json.dumps({"rows": list(rows), "runs": str(runs)}))


app.command("train")(train_cmd)
app.command("train-all")(train_all_cmd)
app.command("eval")(eval_cmd)
app.command("plan")(plan_cmd)
register_report(app)


def main() -> None:
    app()


if __name__ == "__main__":  # torchrun --nproc-per-node N -m drift.cli train ...
    main()
