"""Every ``dvc.yaml`` stage lists the project code its command runs.

A stage whose command imports a module that its ``deps`` do not cover is not re-run when
that module changes, and ``dvc repro`` then reports results of older code as current
(the evaluation stages missed ``drift/models`` this way, so a sampler change left the
tables as they were). The imports are read statically from the source, function-level
ones included, from the module that registers the stage's command; the planners are
loaded by name, so ``drift train``/``eval``/``report`` also run every ``drift/models``
module. What is left out on purpose is ``PLUMBING``: how a command parses its flags,
reports errors and progress, writes files atomically and where it runs, none of which
changes what it writes (``tests/pipeline/test_executor_ray.py`` and the byte-identity
tests check that for the executor and the thread counts).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from pipeline.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drift", "pipeline", "schemas")
PLUMBING = {
    "pipeline/__init__.py": "the version string",
    "pipeline/cli.py": "the command table",
    "pipeline/cliutil.py": "flags, progress bars and error lines",
    "pipeline/errors.py": "error types and exit codes",
    "pipeline/atomic.py": "temp files and renames (what is written comes from the stage)",
    "pipeline/executor.py": "local or Ray: the same bytes",
    "pipeline/config.py": "reading params.yaml, whose sections are the stages' params",
    "pipeline/robot.py": "reading the robot profile, whose keys are the stages' params",
    "pipeline/numerics.py": "the CPU's vector kernels (environment, like numpy's version)",
    "drift/__init__.py": "the version string",
    "drift/cli.py": "flags",
    "drift/errors.py": "error types and exit codes",
    "drift/params.py": "checks of flags and params",
}
DRIFT_ENTRIES = {
    "train": ["drift.train"],
    "eval": ["drift.evaluate"],
    "report": ["drift.report"],
}


def _module_file(name: str) -> Path | None:
    path = ROOT.joinpath(*name.split("."))
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def _imports(path: Path) -> set[str]:
    parts = path.relative_to(ROOT).with_suffix("").parts
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = parts[: len(parts) - node.level]
                if path.name == "__init__.py":
                    base = parts[: len(parts) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)  # submodules imported by name
    return {m for m in found if m.split(".")[0] in PACKAGES}


def closure(modules: list[str]) -> set[str]:
    """Repository paths of every project module that importing ``modules`` runs."""
    seen: set[Path] = set()
    todo = list(modules)
    while todo:
        name = todo.pop()
        path = _module_file(name)
        if path is None or path in seen:
            continue
        seen.add(path)
        parents = name.split(".")
        todo.extend(".".join(parents[:i]) for i in range(1, len(parents)))
        todo.extend(_imports(path))
    return {p.relative_to(ROOT).as_posix() for p in seen}


def _entries(cmd: str) -> list[str]:
    words = cmd.split()
    if words[0] == "drift-data":
        return [COMMANDS[words[1]]]
    assert words[0] == "drift", cmd
    models = [f"drift.models.{p.stem}" for p in sorted((ROOT / "drift" / "models").glob("*.py"))]
    return DRIFT_ENTRIES[words[1]] + models


def _stages() -> dict[str, dict[str, object]]:
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    return {name: st.get("do", st) for name, st in stages.items()}


def _covered(path: str, deps: list[str]) -> bool:
    return any(path == d or path.startswith(d.rstrip("/") + "/") for d in deps)


def _trivial_init(path: str) -> bool:
    """A package's ``__init__.py`` that holds a docstring only (it runs no code)."""
    if not path.endswith("__init__.py"):
        return False
    body = ast.parse((ROOT / path).read_text()).body
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


@pytest.mark.parametrize("name", sorted(_stages()))
def test_a_stage_depends_on_the_code_its_command_runs(name: str) -> None:
    stage = _stages()[name]
    deps = [d for d in stage.get("deps", []) if isinstance(d, str)]  # type: ignore[attr-defined]
    runs = closure(_entries(str(stage["cmd"])))
    missing = sorted(
        p for p in runs if p not in PLUMBING and not _trivial_init(p) and not _covered(p, deps)
    )
    assert missing == [], f"{name}: add these to its deps in dvc.yaml: {missing}"


def test_the_closure_follows_function_level_and_relative_imports() -> None:
    # drift.report imports drift.evaluate inside a function; pipeline.io.commands reaches
    # the readers through relative and package imports
    assert "drift/evaluate.py" in closure(["drift.report"])
    assert "pipeline/io/readers/mcap_file.py" in closure(["pipeline.io.commands"])
    assert "drift/cli.py" not in closure(["drift.evaluate"])


def test_plumbing_names_files_that_exist() -> None:
    assert [p for p in PLUMBING if not (ROOT / p).is_file()] == []
