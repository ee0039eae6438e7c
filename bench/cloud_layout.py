"""Should a sample's cloud be stored as (N, 3) rows instead of a flat N·3 list? (issue 15)

    python bench/cloud_layout.py [--shard dataset/test/part-00000.parquet] [--runs 5]

Rewrites one shard's ``lidar_xyz`` column as ``large_list<fixed_size_list<float32, 3>>``,
writes both tables with the shard writer's compression (zstd level 1), and reads each
column back into one (N, 3) numpy array per row (best of ``--runs``). Prints the sizes and
times and writes ``bench/out/cloud_layout.json``; the ratio is nested over flat.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]


def nested_table(t: pa.Table) -> pa.Table:
    """``t`` with ``lidar_xyz`` as a list of xyz triples (the same values)."""
    flat = t.column("lidar_xyz").combine_chunks()
    offsets = pa.array((flat.offsets.to_numpy() // 3).astype(np.int64))
    triples = pa.FixedSizeListArray.from_arrays(flat.values, 3)
    nested = pa.LargeListArray.from_arrays(offsets, triples)
    field = pa.field("lidar_xyz", nested.type, nullable=False)
    return t.set_column(t.schema.get_field_index("lidar_xyz"), field, nested)


def read_clouds(path: Path, nested: bool) -> list[np.ndarray]:
    col = pq.read_table(path, columns=["lidar_xyz"]).column(0).combine_chunks()
    o = col.offsets.to_numpy()
    if nested:
        v = np.asarray(col.values.values).reshape(-1, 3)
        return [v[o[i] : o[i + 1]] for i in range(len(col))]
    v = np.asarray(col.values)
    return [v[o[i] : o[i + 1]].reshape(-1, 3) for i in range(len(col))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shard", type=Path, default=ROOT / "dataset" / "test" / "part-00000.parquet")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "cloud_layout.json")
    args = ap.parse_args()
    t = pq.read_table(args.shard)
    layouts = {"flat": t, "nested": nested_table(t)}
    res: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, table in layouts.items():
            path = Path(tmp) / f"{name}.parquet"
            pq.write_table(table, path, compression="zstd", compression_level=1)
            best = float("inf")
            for _ in range(args.runs):
                start = time.perf_counter()
                clouds = read_clouds(path, name == "nested")
                best = min(best, time.perf_counter() - start)
            res[name] = {"mb": round(path.stat().st_size / 1e6, 3), "read_s": round(best, 4)}
        a = read_clouds(Path(tmp) / "flat.parquet", False)
        assert all(np.array_equal(x, y) for x, y in zip(a, clouds, strict=True))
    body = {
        "shard": str(args.shard),
        "rows": t.num_rows,
        **res,
        "size_ratio": round(res["nested"]["mb"] / res["flat"]["mb"], 4),
        "read_ratio": round(res["nested"]["read_s"] / res["flat"]["read_s"], 3),
    }
    print(json.dumps(body))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(body, indent=2) + "\n")


if __name__ == "__main__":
    main()
