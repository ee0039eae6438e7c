"""The ``.npz`` writer: arrays in, the same bytes out under any CPython (issue 12 item 5).

``np.savez_compressed`` writes zip64 records into each entry's local header, and what
those records hold changed between CPython patch releases; the project's writer writes
none, and fixes every other field that could vary.
"""

from __future__ import annotations

import io
import struct
import zipfile
from typing import TYPE_CHECKING

import numpy as np
import pytest

from pipeline.atomic import npz_bytes, write_npz
from pipeline.grids.occupancy_map import OccupancyMap

if TYPE_CHECKING:
    from pathlib import Path

LOCAL = b"PK\x03\x04"


def _arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    return {
        "grid": (rng.random((40, 30)) > 0.8).astype(np.uint8),
        "cost": rng.random((40, 30)).astype(np.float32),
        "lethal": rng.random((40, 30)) > 0.9,
        "origin": np.array([-12.5, 3.25]),
        "resolution": np.float64(0.1),
    }


def _local_headers(data: bytes) -> list[dict[str, int]]:
    """Every entry's local file header, read from the raw bytes (not through zipfile)."""
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        offsets = [info.header_offset for info in zf.infolist()]
    out = []
    for off in offsets:
        assert data[off : off + 4] == LOCAL
        _ver, flags, _method, mtime, mdate, _crc, csize, usize, _nlen, xlen = struct.unpack(
            "<HHHHHIIIHH", data[off + 4 : off + 30]
        )
        out.append({"flags": flags, "time": mtime, "date": mdate, "csize": csize,
                    "usize": usize, "extra_len": xlen})  # fmt: skip
    return out


def test_round_trip_keeps_every_array_dtype_and_shape() -> None:
    arrays = _arrays()
    with np.load(io.BytesIO(npz_bytes(arrays))) as z:
        assert sorted(z.files) == sorted(arrays)
        for key, value in arrays.items():
            assert z[key].dtype == value.dtype and z[key].shape == value.shape
            np.testing.assert_array_equal(z[key], value)


def test_headers_hold_no_zip64_record_no_clock_and_real_sizes() -> None:
    data = npz_bytes(_arrays())
    headers = _local_headers(data)
    assert len(headers) == 5
    for h in headers:
        assert h["extra_len"] == 0  # no zip64 (or any) extra field
        assert h["flags"] & 0x08 == 0  # sizes in the header, no data descriptor after
        assert (h["date"], h["time"]) == ((0 << 9) | (1 << 5) | 1, 0)  # 1980-01-01 00:00
        assert 0 < h["csize"] < 0xFFFFFFFF and 0 < h["usize"] < 0xFFFFFFFF
    assert b"PK\x06\x06" not in data  # no zip64 end-of-central-directory record


def test_the_header_check_finds_numpys_zip64_records() -> None:
    """The check above can fail: numpy's own writer puts a zip64 extra in every header."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **_arrays())
    assert all(h["extra_len"] > 0 for h in _local_headers(buf.getvalue()))


def test_same_arrays_same_bytes_and_order_matters() -> None:
    arrays = _arrays()
    assert npz_bytes(arrays) == npz_bytes({k: v.copy() for k, v in arrays.items()})
    flipped = dict(reversed(list(arrays.items())))
    assert npz_bytes(flipped) != npz_bytes(arrays)


def test_occupancy_map_files_are_the_writers_bytes(tmp_path: Path) -> None:
    a = _arrays()
    grid = OccupancyMap(a["grid"], a["lethal"], a["cost"], a["origin"], 0.1, 0.5)
    path = tmp_path / "occupancy.npz"
    grid.save(path)
    expected = npz_bytes({
        "grid": a["grid"], "lethal": a["lethal"], "cost": a["cost"], "origin": a["origin"],
        "resolution": np.float64(0.1), "inflation_m": np.float64(0.5),
    })  # fmt: skip
    assert path.read_bytes() == expected
    back = OccupancyMap.load(path)
    np.testing.assert_array_equal(back.cost, a["cost"])
    assert not list(tmp_path.glob(".*tmp"))


def test_write_npz_refuses_objects_instead_of_pickling(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="pickle"):
        write_npz(tmp_path / "x.npz", bad=np.array([{"a": 1}], dtype=object))
    assert not (tmp_path / "x.npz").exists()
