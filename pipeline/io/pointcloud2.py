"""sensor_msgs/PointCloud2 -> numpy columns, with one structured view and no per-point loop.

Handles any field layout and order, all eight PointField datatypes, padded
``point_step``, ``row_step`` padding of organized clouds (height > 1), and
either byte order. Points with a non-finite coordinate are dropped and counted,
and so are exact ``(0, 0, 0)`` points, which drivers such as Ouster's emit for
beams with no return (a real return cannot lie at the sensor origin).

Column mapping:

* ``x``, ``y``, ``z`` -> float32 (required);
* ``intensity`` -> float32, only from a field named ``intensity``;
* ``ring`` (or ``channel``) -> uint16;
* ``t_offset`` -> float32 seconds since the scan stamp, from the first of ``time``,
  ``t``, ``timestamp``, ``time_stamp``. Rule: float fields are seconds, integer fields
  are nanoseconds; a value that looks absolute (over :data:`ABSOLUTE_TIME_S` seconds)
  has the header stamp subtracted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import BagFormatError

# PointField.datatype -> numpy kind/size (sensor_msgs/PointField constants 1..8)
DATATYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
INTENSITY_FIELDS = ("intensity",)
RING_FIELDS = ("ring", "channel")
TIME_FIELDS = ("time", "t", "timestamp", "time_stamp")
NS_PER_S = 1_000_000_000
# A per-point time above this many seconds is an absolute (epoch) time, not an offset.
ABSOLUTE_TIME_S = 1.0e6


@dataclass(frozen=True)
class Cloud:
    """Decoded points of one scan (all arrays have the same length)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    intensity: np.ndarray | None
    ring: np.ndarray | None
    t_offset: np.ndarray | None
    n_nonfinite: int
    n_zero: int

    @property
    def n_points(self) -> int:
        return int(self.x.shape[0])


@dataclass(frozen=True)
class FieldSpec:
    """One PointField (name, byte offset, datatype constant, element count)."""

    name: str
    offset: int
    datatype: int
    count: int = 1


def _first(fields: dict[str, FieldSpec], names: tuple[str, ...]) -> FieldSpec | None:
    for n in names:
        if n in fields:
            return fields[n]
    return None


def decode(
    fields: list[FieldSpec],
    data: np.ndarray | bytes | memoryview,
    *,
    width: int,
    height: int,
    point_step: int,
    row_step: int,
    is_bigendian: bool,
    stamp_ns: int = 0,
    where: str = "PointCloud2",
) -> Cloud:
    """Decode one PointCloud2 payload into float32/uint16 columns.

    Raises:
        BagFormatError: The layout is inconsistent (fields outside ``point_step``, data
            shorter than ``height * row_step``, no x/y/z, unknown datatype).
    """
    by_name: dict[str, FieldSpec] = {}
    for f in fields:
        by_name.setdefault(f.name, f)
    missing = [c for c in ("x", "y", "z") if c not in by_name]
    if missing:
        raise BagFormatError(f"{where}: PointCloud2 has no {'/'.join(missing)} field")
    wanted = {c: by_name[c] for c in ("x", "y", "z")}
    for key, aliases in (
        ("intensity", INTENSITY_FIELDS),
        ("ring", RING_FIELDS),
        ("t", TIME_FIELDS),
    ):
        spec = _first(by_name, aliases)
        if spec is not None:
            wanted[key] = spec
    order = ">" if is_bigendian else "<"
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    for key, spec in wanted.items():
        kind = DATATYPES.get(spec.datatype)
        if kind is None:
            raise BagFormatError(
                f"{where}: field {spec.name!r} has unknown datatype {spec.datatype}"
            )
        size = int(kind[1])
        if spec.offset < 0 or spec.offset + size > point_step:
            raise BagFormatError(
                f"{where}: field {spec.name!r} (offset {spec.offset}) lies outside "
                f"point_step {point_step}"
            )
        names.append(key)
        formats.append(order + kind)
        offsets.append(spec.offset)
    if width < 0 or height < 0 or point_step <= 0:
        raise BagFormatError(f"{where}: bad cloud size {width}x{height}, point_step {point_step}")
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data
    buf = buf.reshape(-1).view(np.uint8)
    n = width * height
    row_bytes = width * point_step
    if height <= 1:
        row_step = row_bytes  # unused for one row; some drivers leave it 0
    if row_step < row_bytes or buf.size < max(height - 1, 0) * row_step + row_bytes * (height > 0):
        raise BagFormatError(
            f"{where}: data holds {buf.size} bytes, fewer than {height} rows x {width} points "
            f"x {point_step} bytes (row_step {row_step})"
        )
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )
    if n == 0:
        pts = np.zeros(0, dtype=dtype)
    elif height > 1 and row_step != row_bytes:
        rows = np.lib.stride_tricks.as_strided(
            buf, shape=(height, row_bytes), strides=(row_step, 1)
        )
        pts = np.ascontiguousarray(rows).reshape(-1).view(dtype)
    else:
        pts = buf[: n * point_step].view(dtype)
    x = pts["x"].astype(np.float32)
    y = pts["y"].astype(np.float32)
    z = pts["z"].astype(np.float32)
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    zero = (x == 0) & (y == 0) & (z == 0)
    keep = finite & ~zero
    all_kept = bool(keep.all())

    def col(key: str, dt: type) -> np.ndarray | None:
        if key not in wanted:
            return None
        v = pts[key]
        return (v if all_kept else v[keep]).astype(dt)

    t = None
    if "t" in wanted:
        raw = pts["t"] if all_kept else pts["t"][keep]
        t = _time_offsets(raw, stamp_ns)
    if not all_kept:
        x, y, z = x[keep], y[keep], z[keep]
    return Cloud(
        x=x,
        y=y,
        z=z,
        intensity=col("intensity", np.float32),
        ring=col("ring", np.uint16),
        t_offset=t,
        n_nonfinite=int((~finite).sum()),
        n_zero=int((zero & finite).sum()),
    )


def _time_offsets(raw: np.ndarray, stamp_ns: int) -> np.ndarray:
    if raw.dtype.kind == "f":
        # damaged bytes can hold signalling NaNs and huge values, whose casts raise
        # numpy's invalid and overflow flags (a warning line per scan on stderr)
        with np.errstate(invalid="ignore", over="ignore"):
            secs = raw.astype(np.float64)
            if secs.size and float(np.nanmax(np.abs(secs))) > ABSOLUTE_TIME_S:
                secs = secs - stamp_ns / NS_PER_S
            return secs.astype(np.float32)
    ns = raw.astype(np.int64)
    if ns.size and int(ns.max()) > ABSOLUTE_TIME_S * NS_PER_S:
        ns = ns - np.int64(stamp_ns)
    return (ns.astype(np.float64) / NS_PER_S).astype(np.float32)


def decode_msg(msg: Any, where: str = "PointCloud2") -> Cloud:
    """Decode a deserialized ``sensor_msgs/PointCloud2`` message object."""
    stamp_ns = int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)
    fields = [FieldSpec(f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields]
    return decode(
        fields,
        msg.data,
        width=int(msg.width),
        height=int(msg.height),
        point_step=int(msg.point_step),
        row_step=int(msg.row_step),
        is_bigendian=bool(msg.is_bigendian),
        stamp_ns=stamp_ns,
        where=where,
    )
