"""pipeline/numerics.py: the data stages take one floating-point path on AVX2 x86-64."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import numerics

ROOT = Path(__file__).resolve().parents[1]

# sha256 prefixes of float64 exp and log over a fixed input, through numpy's AVX2 (X86_V3)
# loops: what every AVX2 x86-64 machine computes with the pin. Measured with numpy 2.4.6
# (requirements.lock); the AVX-512 loops give 10e5a340635e8cd6 and 90edeba9c557466b.
PORTABLE = {"2.4.6": {"exp": "55d3d1c71aa64ab8", "log": "2a387eab87001b81"}}
NATIVE_AVX512 = {"2.4.6": {"exp": "10e5a340635e8cd6", "log": "90edeba9c557466b"}}

PROBE = """
import hashlib, json, sys
import pipeline
import numpy as np
x = np.linspace(-20.0, 20.0, 4099)
h = lambda a: hashlib.sha256(a.tobytes()).hexdigest()[:16]
print(json.dumps({"exp": h(np.exp(x)), "log": h(np.log(np.abs(x) + 1e-3)),
                  "status": pipeline._numerics.status()}))
"""


def _probe(**env: str) -> dict[str, object]:
    clean = {
        k: v
        for k, v in os.environ.items()
        if k not in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", numerics.OPT_OUT_ENV)
    }
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=ROOT,
        env={**clean, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


def _x86_avx2() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64") and {"avx2", "fma"} <= (
        numerics._cpu_flags()
    )


needs_avx2 = pytest.mark.skipif(not _x86_avx2(), reason="the pin applies to AVX2 x86-64 only")


@needs_avx2
def test_pinned_process_computes_the_avx2_values() -> None:
    got = _probe()
    status = got["status"]
    assert isinstance(status, dict)
    assert status["pinned"] is True
    assert status["numpy_avx512"] is False
    assert status["OPENBLAS_CORETYPE"] == "Haswell"
    want = PORTABLE.get(str(status["numpy"]))
    if want is None:
        pytest.fail(f"numpy {status['numpy']}: not the locked version; add its values here")
    assert {"exp": got["exp"], "log": got["log"]} == want


@needs_avx2
def test_opt_out_keeps_the_native_loops() -> None:
    got = _probe(**{numerics.OPT_OUT_ENV: "1"})
    status = got["status"]
    assert isinstance(status, dict)
    assert status["pinned"] is False
    if not status["numpy_avx512"]:
        # an AVX2 machine: its native loops are the portable ones
        assert got["exp"] == PORTABLE[str(status["numpy"])]["exp"]
        return
    # AVX-512: the native loops round differently, which is what the pin removes
    assert {"exp": got["exp"], "log": got["log"]} == NATIVE_AVX512[str(status["numpy"])]
    assert got["exp"] != PORTABLE[str(status["numpy"])]["exp"]


def test_user_setting_wins() -> None:
    got = _probe(NPY_DISABLE_CPU_FEATURES="AVX512_SPR")
    status = got["status"]
    assert isinstance(status, dict)
    assert status["NPY_DISABLE_CPU_FEATURES"] == "AVX512_SPR"


def test_numpy_imported_first_is_reported_unpinned() -> None:
    code = "import numpy, pipeline, json; print(json.dumps(pipeline._numerics.status()))"
    clean = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=clean,
        capture_output=True,
        text=True,
        check=True,
    )
    status = json.loads(out.stdout)
    assert status["pinned"] is False
    assert status["NPY_DISABLE_CPU_FEATURES"] is None
