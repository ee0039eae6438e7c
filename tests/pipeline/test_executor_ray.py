"""``--executor ray``: one Ray task per bag gives the bytes of ``--executor local``, and a
failed bag is one clean error that names it while the other bags keep their outputs
(issue 10). A local Ray cluster of 2 CPUs is started by each command and stopped after."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]


def _files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / "drift-data"), *args], cwd=cwd, env=env, capture_output=True, text=True
    )


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """Two 12 s simulated bags, and params whose Ray temp folder has a short path (its
    Unix sockets must fit in 107 characters)."""
    root = tmp_path_factory.mktemp("ray")
    ray_tmp = Path(tempfile.mkdtemp(prefix="rayt", dir="/tmp"))
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["executor"] = {"backend": "local", "num_cpus": 2, "temp_dir": str(ray_tmp)}
    p["bags"] = ["sim/*.mcap"]
    (root / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    env = {
        **os.environ,
        "DRIFT_NO_PROGRESS": "1",
        "RAY_USAGE_STATS_ENABLED": "0",
        "COLUMNS": "300",
    }
    done = _run(["simulate", "--worlds", "2", "--duration-s", "12", "--out", "sim"], root, env)
    assert done.returncode == 0, done.stderr
    yield root, env
    shutil.rmtree(ray_tmp, ignore_errors=True)


def test_ray_gives_the_local_bytes_for_extract_and_register(
    work: tuple[Path, dict[str, str]],
) -> None:
    root, env = work
    outputs: dict[str, dict[str, dict[str, str]]] = {}
    for backend in ("local", "ray"):
        for stage, args in (
            ("extract", ["extract", "--out", "extract"]),
            ("register", ["register", "extract", "--out", "register", "--report", "reg.json"]),
        ):
            done = _run([*args, "--executor", backend], root, env)
            assert done.returncode == 0, done.stderr
            outputs.setdefault(backend, {})[stage] = _files(root / stage)
        assert len(outputs[backend]["extract"]) > 4  # both bags' tables and manifests
        for stage in ("extract", "register"):
            shutil.rmtree(root / stage)  # the other backend writes the same paths afresh
    assert outputs["ray"] == outputs["local"]


def test_a_failed_bag_is_one_clean_error_and_the_others_are_kept(
    work: tuple[Path, dict[str, str]],
) -> None:
    root, env = work
    bad = root / "sim" / "broken.mcap"
    bad.write_bytes(b"")  # a zero-byte log: the extract refuses it (exit 4)
    try:
        done = _run(["extract", "--out", "extract_fail", "--executor", "ray"], root, env)
    finally:
        bad.unlink()
    assert done.returncode == 4, done.stderr
    assert "Traceback" not in done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: sim/broken.mcap: ")
    assert "1 of 3 bags failed" in last
    kept = sorted(p.name for p in (root / "extract_fail").iterdir() if p.is_dir())
    assert len(kept) == 2 and all(
        (root / "extract_fail" / k / "scans.parquet").is_file() for k in kept
    )


def test_an_unknown_executor_is_a_usage_error(work: tuple[Path, dict[str, str]]) -> None:
    root, env = work
    done = _run(["register", "extract", "--executor", "dask"], root, env)
    assert done.returncode == 2
    assert "dask" in done.stderr and "local" in done.stderr and "ray" in done.stderr


_JOINED = """
import json, sys
import pipeline
from pipeline import numerics
from pipeline.executor import ExecutorConfig, Task, run_tasks
cfg = ExecutorConfig(backend="ray", address=sys.argv[1])
(worker,) = run_tasks([Task("w", numerics.status)], cfg, description="status")
print(json.dumps({"driver": numerics.status(), "sent": numerics.worker_env(), "worker": worker}))
"""


def test_a_joined_cluster_takes_the_drivers_numeric_path(tmp_path: Path) -> None:
    """`--address`: the workers of a cluster that `ray start` began, without the pin's
    variables, get them through the job's runtime_env (pipeline/numerics.py).

    A worker that imports ``pipeline`` before numpy pins itself; this cluster's Python
    processes import numpy at start-up (a ``sitecustomize`` on their PYTHONPATH), as a
    worker that ran someone else's task first would have, so only the runtime_env
    can reach them.
    """
    import json
    import signal
    import socket

    pin_vars = ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "DRIFT_NATIVE_SIMD")
    clean = {k: v for k, v in os.environ.items() if k not in pin_vars}
    clean.update(RAY_USAGE_STATS_ENABLED="0", DRIFT_NO_PROGRESS="1")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_tmp = Path(tempfile.mkdtemp(prefix="rayj", dir="/tmp"))
    early = tmp_path / "early"
    early.mkdir()
    (early / "sitecustomize.py").write_text("import numpy\n")
    cluster_env = {**clean, "PYTHONPATH": str(early)}
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", "--block", "--num-cpus", "1",
         "--node-ip-address", "127.0.0.1", "--port", str(port),
         "--include-dashboard", "false", "--temp-dir", str(ray_tmp)],
        env=cluster_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    try:
        done = None
        for _ in range(3):  # the head takes a few seconds to listen
            done = subprocess.run(
                [sys.executable, "-c", _JOINED, f"127.0.0.1:{port}"],
                env=clean, capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            if done.returncode == 0:
                break
        assert done is not None and done.returncode == 0, done and done.stderr[-2000:]
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
        shutil.rmtree(ray_tmp, ignore_errors=True)
    got = json.loads(done.stdout.strip().splitlines()[-1])
    driver, sent, worker = got["driver"], got["sent"], got["worker"]
    if not driver["pinned"]:
        pytest.skip("this machine takes no pinned path (not x86-64 with AVX2 and FMA)")
    assert sent == {
        "NPY_DISABLE_CPU_FEATURES": driver["NPY_DISABLE_CPU_FEATURES"],
        "OPENBLAS_CORETYPE": driver["OPENBLAS_CORETYPE"],
    }
    for name, value in sent.items():
        assert worker[name] == value
    # the worker's numpy runs the driver's loops (on an AVX-512 machine: not AVX-512)
    assert worker["numpy_avx512"] == driver["numpy_avx512"] is False
