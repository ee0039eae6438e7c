"""PointCloud2 decoding: random layouts against a per-point reference decode."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import BagFormatError
from pipeline.io.pointcloud2 import DATATYPES, FieldSpec, decode

STRUCT = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}
NAMES = ("x", "y", "z", "intensity", "ring", "t")


#: a per-point time far past ABSOLUTE_TIME_S: an epoch stamp, in seconds
EPOCH_S = 1_700_000_000


@st.composite
def clouds(draw: st.DrawFn) -> dict[str, object]:
    """A random cloud: field order, datatypes (integer xyz too), element counts above 1,
    gaps, padding, byte order, rows (none too), and per-point times relative or absolute."""
    names = list(NAMES[:3]) + [n for n in NAMES[3:] if draw(st.booleans())]
    if draw(st.booleans()):
        names.append("rgb")  # a field the decoder does not read, here with count 1-3
    names = draw(st.permutations(names))
    fields, offset = [], 0
    for name in names:
        if name in ("x", "y", "z"):
            dtype = draw(st.sampled_from(list(DATATYPES)))
        elif name == "ring":
            dtype = draw(st.sampled_from([2, 4, 6]))
        elif name == "t":
            dtype = draw(st.sampled_from([6, 7, 8]))
        else:
            dtype = draw(st.sampled_from(list(DATATYPES)))
        # the decoder reads the first element of a field with count > 1
        count = 1 if name in ("x", "y", "z") else draw(st.integers(1, 3))
        offset += draw(st.integers(0, 3))  # unaligned gaps are legal
        fields.append(FieldSpec(name, offset, dtype, count))
        offset += int(DATATYPES[dtype][1]) * count
    point_step = offset + draw(st.integers(0, 9))
    width = draw(st.integers(0, 12))
    height = draw(st.integers(0, 3))
    row_pad = draw(st.integers(0, 7)) if height > 1 else 0
    big = draw(st.booleans())
    seed = draw(st.integers(0, 2**16))
    t_dtype = next((f.datatype for f in fields if f.name == "t"), None)
    return {
        "fields": fields,
        "point_step": point_step,
        "width": width,
        "height": height,
        "row_step": width * point_step + row_pad,
        "big": big,
        "seed": seed,
        "nan_frac": draw(st.sampled_from([0.0, 0.3])),
        # float64 times may be absolute (the header stamp is then subtracted)
        "absolute_t": t_dtype == 8 and draw(st.booleans()),
        "stamp_ns": EPOCH_S * 1_000_000_000 + draw(st.integers(0, 10**9 - 1)),
    }


def _value(
    rng: np.random.Generator, dtype: int, name: str, nan: bool, absolute_t: bool = False
) -> float | int:
    kind = DATATYPES[dtype]
    if kind[0] == "f":
        if nan and name in ("x", "y", "z"):
            return float(rng.choice([np.nan, np.inf, -np.inf]))
        if absolute_t and name == "t":
            return EPOCH_S + float(rng.uniform(0.0, 2.0))
        return float(np.float32(rng.uniform(-50, 50)))
    info = np.iinfo(np.dtype(kind))
    return int(rng.integers(max(info.min, -1000), min(info.max, 60000) + 1))


def _build(c: dict[str, object]) -> tuple[bytes, list[dict[str, float | int]]]:
    rng = np.random.default_rng(int(c["seed"]))  # type: ignore[call-overload]
    fields: list[FieldSpec] = c["fields"]  # type: ignore[assignment]
    order = ">" if c["big"] else "<"
    width, height = int(c["width"]), int(c["height"])  # type: ignore[call-overload]
    step, row_step = int(c["point_step"]), int(c["row_step"])  # type: ignore[call-overload]
    buf = bytearray(rng.integers(0, 256, height * row_step, dtype=np.uint8).tobytes())
    points = []
    for r in range(height):
        for i in range(width):
            nan = rng.random() < float(c["nan_frac"])  # type: ignore[arg-type]
            p = {}
            for f in fields:
                v = _value(rng, f.datatype, f.name, nan, bool(c["absolute_t"]))
                struct.pack_into(
                    order + STRUCT[f.datatype], buf, r * row_step + i * step + f.offset, v
                )
                p[f.name] = struct.unpack_from(
                    order + STRUCT[f.datatype], buf, r * row_step + i * step + f.offset
                )[0]
            points.append(p)
    return bytes(buf), points


@settings(max_examples=60, deadline=None)
@given(clouds())
def test_decode_matches_reference(c: dict[str, object]) -> None:
    data, ref = _build(c)
    cloud = decode(
        c["fields"],  # type: ignore[arg-type]
        data,
        width=int(c["width"]),  # type: ignore[call-overload]
        height=int(c["height"]),  # type: ignore[call-overload]
        point_step=int(c["point_step"]),  # type: ignore[call-overload]
        row_step=int(c["row_step"]),  # type: ignore[call-overload]
        is_bigendian=bool(c["big"]),
        stamp_ns=int(c["stamp_ns"]),  # type: ignore[call-overload]
    )
    kept = [
        p
        for p in ref
        if all(np.isfinite(p[k]) for k in "xyz")
        and not (p["x"] == 0 and p["y"] == 0 and p["z"] == 0)
    ]
    assert cloud.n_points == len(kept)
    assert cloud.n_nonfinite == sum(not all(np.isfinite(p[k]) for k in "xyz") for p in ref)
    for k in "xyz":
        np.testing.assert_array_equal(getattr(cloud, k), np.array([p[k] for p in kept], np.float32))
    names = {f.name for f in c["fields"]}  # type: ignore[attr-defined]
    if "intensity" in names:
        assert cloud.intensity is not None
        np.testing.assert_array_equal(
            cloud.intensity, np.array([p["intensity"] for p in kept], np.float32)
        )
    else:
        assert cloud.intensity is None
    if "ring" in names:
        assert cloud.ring is not None
        np.testing.assert_array_equal(
            cloud.ring, np.array([p["ring"] for p in kept]).astype(np.uint16)
        )
    else:
        assert cloud.ring is None
    if "t" in names:
        assert cloud.t_offset is not None and cloud.t_offset.shape == (len(kept),)
        t_float = DATATYPES[next(f.datatype for f in c["fields"] if f.name == "t")][0] == "f"  # type: ignore[attr-defined]
        stamp_s = int(c["stamp_ns"]) / 1e9  # type: ignore[call-overload]
        # the rule: float times are seconds, integer times nanoseconds; absolute ones
        # (here float64 epoch seconds) lose the header stamp
        want = [
            (p["t"] - stamp_s if c["absolute_t"] else p["t"]) if t_float else p["t"] / 1e9
            for p in kept
        ]
        np.testing.assert_allclose(cloud.t_offset, np.array(want, np.float64), rtol=0, atol=1e-5)
        if c["absolute_t"] and kept:
            assert float(np.abs(cloud.t_offset).max()) < 3.0
    else:
        assert cloud.t_offset is None


def _xyz_fields() -> list[FieldSpec]:
    return [FieldSpec("x", 0, 7), FieldSpec("y", 4, 7), FieldSpec("z", 8, 7)]


def test_time_rules_integer_ns_and_absolute_float() -> None:
    pts = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<u4")])
    pts["x"] = 1.0
    pts["t"] = [0, 50_000_000, 99_000_000]
    fields = [*_xyz_fields(), FieldSpec("t", 12, 6)]
    cloud = decode(
        fields, pts.tobytes(), width=3, height=1, point_step=16, row_step=48, is_bigendian=False
    )
    np.testing.assert_allclose(cloud.t_offset, [0.0, 0.05, 0.099], rtol=1e-6)  # type: ignore[arg-type]
    stamp = 1_700_000_000 * 10**9
    pts2 = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("time", "<f8")])
    pts2["x"] = 1.0
    pts2["time"] = [stamp / 1e9 + 0.01, stamp / 1e9 + 0.02]
    fields2 = [*_xyz_fields(), FieldSpec("time", 12, 8)]
    cloud2 = decode(
        fields2,
        pts2.tobytes(),
        width=2,
        height=1,
        point_step=20,
        row_step=40,
        is_bigendian=False,
        stamp_ns=stamp,
    )
    np.testing.assert_allclose(cloud2.t_offset, [0.01, 0.02], atol=1e-5)  # type: ignore[arg-type]


def test_damaged_float_times_decode_without_numpy_warnings() -> None:
    # found by bench/fuzz.py under -W error: a signalling NaN in a float32 time field
    # (0x7fa00000) set numpy's invalid flag on the cast, a warning line per scan; huge
    # float64 times overflow float32. Both decode, silently, to non-finite offsets.
    pts = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<u4")])
    pts["x"] = 1.0
    pts["t"] = [0x7FA00000, 0, 0x3D4CCCCD]  # sNaN, 0.0, 0.05
    fields = [*_xyz_fields(), FieldSpec("t", 12, 7)]
    wide = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<f8")])
    wide["x"] = 1.0
    wide["t"] = [1e300, 0.01]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cloud = decode(
            fields, pts.tobytes(), width=3, height=1, point_step=16, row_step=48,
            is_bigendian=False,
        )  # fmt: skip
        cloud2 = decode(
            [*_xyz_fields(), FieldSpec("t", 12, 8)], wide.tobytes(), width=2, height=1,
            point_step=20, row_step=40, is_bigendian=False, stamp_ns=10**18,
        )  # fmt: skip
    assert cloud.t_offset is not None and cloud2.t_offset is not None
    assert np.isnan(cloud.t_offset[0])
    np.testing.assert_allclose(cloud.t_offset[1:], [0.0, 0.05], rtol=1e-6)
    assert not np.isfinite(cloud2.t_offset).all()


def test_channel_is_ring_and_zero_points_dropped() -> None:
    pts = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("channel", "<u2")])
    pts["x"] = [0.0, 1.0, 2.0]
    pts["channel"] = [5, 6, 7]
    fields = [*_xyz_fields(), FieldSpec("channel", 12, 4)]
    cloud = decode(
        fields, pts.tobytes(), width=3, height=1, point_step=14, row_step=42, is_bigendian=False
    )
    assert cloud.n_zero == 1
    assert cloud.ring is not None and cloud.ring.tolist() == [6, 7]


@pytest.mark.parametrize(
    ("fields", "step", "data_len", "match"),
    [
        ([FieldSpec("x", 0, 7), FieldSpec("y", 4, 7)], 12, 24, "no z field"),
        ([*_xyz_fields()[:2], FieldSpec("z", 10, 7)], 12, 24, "outside point_step"),
        ([*_xyz_fields()[:2], FieldSpec("z", 8, 9)], 12, 24, "unknown datatype 9"),
        (_xyz_fields(), 12, 20, "fewer than 1 rows x 2 points"),
    ],
)
def test_bad_layouts_raise(fields: list[FieldSpec], step: int, data_len: int, match: str) -> None:
    with pytest.raises(BagFormatError, match=match):
        decode(
            fields,
            bytes(data_len),
            width=2,
            height=1,
            point_step=step,
            row_step=2 * step,
            is_bigendian=False,
        )
