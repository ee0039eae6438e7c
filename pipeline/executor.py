"""Where a stage's per-bag work runs: in this process (``local``) or as Ray tasks (``ray``).

Every stage that works bag by bag (simulate, extract, register, map, label, shard) hands
its bags to :func:`run_tasks` as :class:`Task` objects: a module-level function and its
arguments. ``local`` calls them one after the other, as before. ``ray`` submits one Ray
task per bag, each declaring the CPUs and memory it needs, and collects the results in the
bags' order, so what the stage writes afterwards (summaries, the dataset's ``meta/``) does
not depend on which task finished first. The per-bag functions compute the same bytes in
either place: none of them reads the thread count or the wall clock into a data file.

Ray is started here only when asked for. Without ``address`` a local cluster is started
with its temp folder under the project (``executor.temp_dir``) and usage stats off, and is
stopped when the stage ends; with ``address`` the stage joins a running cluster
(``ray start --head`` prints the address) and leaves it running. The outputs are written by
the tasks to the paths they are given, so on a cluster of several machines those paths
must lie on a filesystem that every node mounts (README "Many bags, many machines").

A task that fails does not stop the others. After every task has ended, the failures are
reported one line per bag and the stage exits with the first failure's code; the bags that
succeeded keep their outputs, and a re-run redoes only what is missing or stale.
"""

from __future__ import annotations

import os
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.errors import ExecutorError, ExitCode, PipelineError, UsageError

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

EXECUTORS = ("local", "ray")
_GB = 1024**3


@dataclass(frozen=True)
class ExecutorConfig:
    """params.yaml ``executor``: where the per-bag stages run.

    Attributes:
        backend: ``local`` (this process, bag after bag) or ``ray`` (one Ray task per bag).
        address: a running Ray cluster to join (``auto``, or the ``HOST:PORT`` that
            ``ray start --head`` prints); ``None`` starts a local cluster for the stage.
        num_cpus: CPUs of the local cluster (``None``: all of this machine's).
        temp_dir: the local cluster's temp folder (sessions, logs, sockets), relative to the
            working directory. Unix sockets live in it, so keep its absolute path short.
    """

    backend: str = "local"
    address: str | None = None
    num_cpus: int | None = None
    temp_dir: str = ".ray"

    def __post_init__(self) -> None:
        if self.backend not in EXECUTORS:
            raise ValueError(f"backend: {self.backend!r}: expected one of {', '.join(EXECUTORS)}")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise ValueError(f"num_cpus: {self.num_cpus}: expected at least 1")


def available_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS tells it, else all)."""
    affinity = getattr(os, "sched_getaffinity", None)
    if affinity is not None:
        return max(len(affinity(0)), 1)
    return os.cpu_count() or 1


@dataclass(frozen=True)
class Task:
    """One bag's work: ``fn(*args, **kwargs)``, reported under ``key`` (the bag).

    ``cpus`` and ``memory_gb`` are what the task declares to Ray's scheduler; ``fn`` must
    be importable by name (a module-level function), and its arguments and result
    picklable.
    """

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    cpus: float = 1.0
    memory_gb: float = 1.0


@dataclass(frozen=True)
class _Failure:
    key: str
    message: str
    code: int
    bug: bool


def _call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    """Run one task inside a Ray worker; a failure comes back as a value, not a traceback."""
    os.environ["DRIFT_NO_PROGRESS"] = "1"  # the driver shows progress across tasks
    try:
        return ("ok", fn(*args, **kwargs))
    except PipelineError as err:
        return ("error", str(err), int(err.code))
    except Exception:  # a bug: keep the worker's traceback for the driver's message
        return ("bug", traceback.format_exc(limit=8), 1)


def run_tasks(
    tasks: Sequence[Task],
    cfg: ExecutorConfig,
    *,
    description: str,
    on_result: Callable[[Task, Any], None] | None = None,
) -> list[Any]:
    """Run ``tasks`` where ``cfg`` says; return their results in the tasks' order.

    ``on_result(task, result)`` is called in the driver as each task ends (in completion
    order with Ray). Raises the first failed task's error (by task order), prefixed with
    its bag, after every task has ended and every other failure has been printed.
    """
    if cfg.backend == "local" or not tasks:
        results = []
        for t in tasks:
            r = t.fn(*t.args, **t.kwargs)
            if on_result is not None:
                on_result(t, r)
            results.append(r)
        return results
    return _run_ray(tasks, cfg, description, on_result)


def _start(cfg: ExecutorConfig) -> bool:
    """Connect to (or start) Ray; returns whether this process started the cluster."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    try:
        import ray
    except ImportError:  # pragma: no cover - ray is a dependency
        raise UsageError(
            "executor ray: the 'ray' package is not installed; pip install 'ray>=2.60' "
            "or use --executor local"
        ) from None
    import logging

    from pipeline import numerics

    if ray.is_initialized():
        return False
    # the workers of a joined cluster were started by `ray start`, not by this process:
    # the job's runtime_env gives them the same numeric path (pipeline/numerics.py)
    env = numerics.worker_env()
    runtime_env = {"env_vars": env} if env else None
    try:
        if cfg.address is not None:
            ray.init(
                address=cfg.address,
                runtime_env=runtime_env,
                logging_level=logging.WARNING,
                log_to_driver=True,
            )
            return False
        temp = Path(cfg.temp_dir).absolute()
        temp.mkdir(parents=True, exist_ok=True)
        ray.init(
            num_cpus=cfg.num_cpus or available_cpus(),
            include_dashboard=False,
            _temp_dir=str(temp),
            runtime_env=runtime_env,
            logging_level=logging.WARNING,
            log_to_driver=True,
        )
    except (ConnectionError, RuntimeError, ValueError, OSError) as err:
        where = cfg.address if cfg.address is not None else f"a local cluster in {cfg.temp_dir}"
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ExecutorError(
            f"ray: cannot start or join {where}: {first}; start one with 'ray start --head' "
            "and pass --address HOST:PORT, or use --executor local"
        ) from None
    return True


def _run_ray(
    tasks: Sequence[Task],
    cfg: ExecutorConfig,
    description: str,
    on_result: Callable[[Task, Any], None] | None,
) -> list[Any]:
    import ray

    from pipeline.cliutil import err_console, progress

    started = _start(cfg)
    try:
        remote = ray.remote(_call)
        refs = {}
        for i, t in enumerate(tasks):
            ref = remote.options(
                num_cpus=t.cpus, memory=int(t.memory_gb * _GB), name=f"{description}:{t.key}"
            ).remote(t.fn, t.args, t.kwargs)
            refs[ref] = i
        results: list[Any] = [None] * len(tasks)
        failures: dict[int, _Failure] = {}
        pending = list(refs)
        with progress() as bar:
            task_id = bar.add_task(f"{description} ({len(tasks)} tasks on ray)", total=len(tasks))
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                i = refs[done[0]]
                t = tasks[i]
                try:
                    out = ray.get(done[0])
                except Exception as err:  # the worker died (killed, out of memory, ...)
                    first = str(err).strip().splitlines()[0] if str(err).strip() else ""
                    died = f"its Ray worker died ({type(err).__name__}: {first})"
                    out = ("died", died, int(ExitCode.EXECUTOR))
                if out[0] == "ok":
                    results[i] = out[1]
                    if on_result is not None:
                        on_result(t, out[1])
                else:
                    failed = _Failure(t.key, out[1], int(out[2]), bug=out[0] == "bug")
                    failures[i] = failed
                    msg = failed.message
                    line = msg.strip().splitlines()[-1] if failed.bug else msg
                    err_console.print(f"[red]failed:[/] {t.key}: {line}")
                bar.advance(task_id)
    finally:
        if started:
            ray.shutdown()
    if failures:
        head = failures[min(failures)]
        tail = f" ({len(failures)} of {len(tasks)} bags failed; the others' outputs are kept)"
        if head.bug:
            raise RuntimeError(f"{head.key}: unexpected error{tail}:\n{head.message}")
        error = ExecutorError(f"{head.key}: {head.message}{tail}")
        error.code = ExitCode(head.code)
        raise error
    return results


def executor_config(
    params: Path | None, backend: str | None = None, address: str | None = None
) -> ExecutorConfig:
    """params.yaml's ``executor`` section with the command line's ``--executor``/``--address``."""
    from pipeline.config import from_section, section

    if backend is not None and backend not in EXECUTORS:
        raise UsageError(f"--executor {backend}: expected one of {', '.join(EXECUTORS)}")
    return from_section(
        ExecutorConfig, section("executor", params), backend=backend, address=address
    )
