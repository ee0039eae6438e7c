"""Atomic writes (temp file in the same folder, fsync, rename) and input hashing."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

PARQUET_COMPRESSION = "zstd"


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


#: temps and set-aside folders carry the writer's pid: ``.NAME.PID.XXXXXXXX.tmp``,
#: ``.NAME.PID.old``
_STALE = re.compile(r"^\..+\.(\d+)\.(?:[A-Za-z0-9_]{8}\.tmp|old)$")


def _pid_prefix(name: str) -> str:
    """``.NAME.PID.``: how every temp name that :func:`sweep_stale` reads begins."""
    return f".{name}.{os.getpid()}."


def staging_dir(folder: Path, name: str) -> Path:
    """A new temp folder in ``folder`` for ``name``, named so that :func:`sweep_stale`
    removes it once this process is gone."""
    return Path(tempfile.mkdtemp(prefix=_pid_prefix(name), suffix=".tmp", dir=folder))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def sweep_stale(folder: Path) -> list[Path]:
    """Remove the temps and set-aside folders in ``folder`` whose writer is gone (a
    kill -9 mid-write leaves them; nothing else removes them). Returns what it removed.

    A writer that is still running keeps its temps, so two commands writing into one
    folder do not break each other.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = _STALE.match(entry.name)
        if m is None or _alive(int(m.group(1))):
            continue
        path = Path(entry.path)
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(path, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                path.unlink()
        removed.append(path)
    return removed


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: the process's umask, read once: temp files and folders are created 0600/0700 by
#: tempfile, and an output must get the permissions a plain open() would give it
_UMASK = _umask()


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temp path beside ``target``; on success fsync it and rename it over ``target``.

    Stale temps of dead writers in the same folder are swept first. A folder at
    ``target`` is a user's mistake (``--png DIR``, ``--out DIR`` for a file): a
    :class:`~pipeline.errors.UsageError`, before anything is written.
    """
    target = Path(target)
    if target.is_dir():
        from pipeline.errors import UsageError

        raise UsageError(
            f"{target}: is a folder; pass the path of the file to write (it may lie inside it)"
        )
    target.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(target.parent)
    fd, tmp_name = tempfile.mkstemp(
        prefix=_pid_prefix(target.name), suffix=".tmp", dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.chmod(0o666 & ~_UMASK)
    try:
        yield tmp
        with tmp.open("rb+") as fh:
            os.fsync(fh.fileno())
        tmp.replace(target)
        _fsync_dir(target.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes(target: Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_text(target: Path, text: str) -> None:
    write_bytes(target, text.encode())


def write_json(target: Path, obj: Any) -> None:
    write_text(target, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def write_table(target: Path, table: pa.Table) -> None:
    """Write one Parquet file (zstd) atomically."""
    with atomic_path(target) as tmp:
        pq.write_table(table, tmp, compression=PARQUET_COMPRESSION)


#: every entry of :func:`write_npz` carries this stamp (the zip format's earliest date)
_NPZ_DATE = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: dict[str, Any]) -> bytes:
    """A compressed ``.npz`` (what ``np.load`` reads) whose bytes depend on the arrays only.

    ``np.savez_compressed`` opens each entry with ``force_zip64=True``, and what CPython
    writes into that entry's local header changed between patch releases (3.11.2 and
    3.11.7 give different bytes for the same arrays). Each entry here is a whole ``.npy``
    written in one call, with a fixed date and no zip64 records (entries stay far below
    4 GiB), so the headers are the same under every CPython; the deflate stream is zlib's
    (docs/DECISIONS.md "One answer per input").
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", allowZip64=False) as zf:
        for name, value in arrays.items():
            npy = io.BytesIO()
            np.lib.format.write_array(npy, np.asanyarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_NPZ_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o600 << 16
            zf.writestr(info, npy.getvalue())
    return buf.getvalue()


def write_npz(target: Path, **arrays: Any) -> None:
    """Write :func:`npz_bytes` of ``arrays`` atomically."""
    write_bytes(target, npz_bytes(arrays))


@contextlib.contextmanager
def atomic_dir(target: Path) -> Iterator[Path]:
    """Yield a temp folder beside ``target``; on success it replaces ``target`` whole.

    Stale temps of dead writers in the same folder are swept first.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(target.parent)
    tmp = staging_dir(target.parent, target.name)
    tmp.chmod(0o777 & ~_UMASK)
    try:
        yield tmp
        if target.exists():
            old = target.with_name(f"{_pid_prefix(target.name)}old")
            shutil.rmtree(old, ignore_errors=True)
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
        _fsync_dir(target.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def params_hash(obj: Any) -> str:
    """A short stable hash of a JSON-able params object."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]
