"""One floating-point path for the data stages on every x86-64 machine with AVX2.

numpy picks its vector loops at import time from the CPU it finds (``__cpu_dispatch__``:
X86_V3 is AVX2, X86_V4 and the AVX512_* groups are AVX-512), and the loops do not round
alike: on the same input, float64 ``exp`` and ``log`` and float32 ``arctan2`` and
``power`` differ in the last bits between the AVX2 and the AVX-512 loop (measured with
numpy 2.4.6; ``tests/test_numerics.py`` pins the values). Those bits cross hard
thresholds downstream (ICP acceptance, keyframes, occupancy evidence, goal draws), so
the same logs gave a different simulated drive and dataset on an AVX-512 machine than
on an AVX2 one. OpenBLAS (bundled with numpy and with scipy, built DYNAMIC_ARCH) likewise
picks a kernel per CPU (SkylakeX on AVX-512, Haswell on AVX2).

:func:`pin` turns numpy's AVX-512 loops off and asks OpenBLAS for its Haswell kernels,
the path every AVX2 x86-64 machine takes anyway. It only sets environment variables, so
it must run before numpy is first imported: ``pipeline/__init__.py`` calls it, and
``drift-data`` / ``drift`` import this package before numpy. Child processes (DVC's
stage shells, DataLoader workers, and the workers of the local Ray cluster that
``--executor ray`` starts) inherit the variables. The workers of a cluster joined with
``--address`` were started by ``ray start``, not by us: :func:`worker_env` gives the
variables to pass them as the job's ``runtime_env`` (``pipeline.executor`` does), so they
take the same path. Every node must then have AVX2 and FMA (x86-64 servers since 2013);
on a node without them, OpenBLAS's Haswell kernels would fault.

It leaves alone:

- variables the user set (``os.environ.setdefault``);
- a process that imported numpy first (a notebook that did ``import numpy`` before
  ``import pipeline``): then :func:`status` reports ``pinned: False``;
- machines that are not x86-64, or lack AVX2/FMA (their loops differ anyway);
- everything when ``DRIFT_NATIVE_SIMD=1`` (the CPU's fastest loops, and bytes that may
  differ from other machines').

Not covered: Open3D and PyTorch kernels, and library versions (``requirements.lock`` pins
those for ``make``). The pin changes the bytes on an AVX-512 machine (that is its point);
two runs on one machine agree with it as without it (``tests/e2e/test_determinism.py``).
"""

from __future__ import annotations

import os
import platform
import sys

OPT_OUT_ENV = "DRIFT_NATIVE_SIMD"
# numpy >= 2.0's names of the AVX-512 dispatch groups (pyproject.toml asks for numpy >= 2);
# names a CPU does not have are ignored by numpy
NUMPY_DISABLED = "X86_V4 AVX512_ICL AVX512_SPR"
OPENBLAS_CORE = "Haswell"
# the variables the pin sets, and their values
PIN_ENV = {"NPY_DISABLE_CPU_FEATURES": NUMPY_DISABLED, "OPENBLAS_CORETYPE": OPENBLAS_CORE}

_PINNED = False


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pin() -> bool:
    """Set the variables for the portable path; True when this process is pinned."""
    global _PINNED
    if os.environ.get(OPT_OUT_ENV, "") == "1":
        return False
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    if "numpy" in sys.modules:
        return _PINNED
    # Haswell's kernels need AVX2 and FMA: on an older CPU OpenBLAS would fault
    if not {"avx2", "fma"} <= _cpu_flags():
        return False
    for name, value in PIN_ENV.items():
        os.environ.setdefault(name, value)
    _PINNED = True
    return True


def worker_env() -> dict[str, str]:
    """The pin's variables as this process has them, for processes we did not start.

    Empty when this process is not pinned (opted out, not x86-64 with AVX2, or numpy came
    first): the workers then take their own CPU's path, as this process does.
    """
    if not _PINNED:
        return {}
    return {k: os.environ[k] for k in PIN_ENV if k in os.environ}


def status() -> dict[str, object]:
    """The numeric path this process runs on, for a diagnosis (``python -c "import pipeline;
    print(pipeline._numerics.status())"``) and tests; it imports numpy."""
    import numpy as np
    from numpy._core._multiarray_umath import __cpu_features__

    return {
        "pinned": _PINNED,
        "numpy": np.__version__,
        "numpy_avx512": bool(__cpu_features__.get("X86_V4", False)),
        "NPY_DISABLE_CPU_FEATURES": os.environ.get("NPY_DISABLE_CPU_FEATURES"),
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
    }
