"""Occupancy map exports: ROS map_server (PGM + YAML) and a PNG preview."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from pipeline.atomic import atomic_path, write_bytes, write_text
from pipeline.grids.occupancy_map import FREE, OCCUPIED, UNKNOWN

if TYPE_CHECKING:
    from pipeline.grids.occupancy_map import OccupancyMap

# map_saver's trinary pixel values; with negate 0, occupancy = (255 - pixel) / 255
PGM_OCCUPIED = 0
PGM_FREE = 254
PGM_UNKNOWN = 205
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


def to_pgm_pixels(grid: np.ndarray) -> np.ndarray:
    """uint8 image rows (top row = max y) of a ``[iy, ix]`` occupancy grid."""
    img = np.full(grid.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[grid == FREE] = PGM_FREE
    img[grid == OCCUPIED] = PGM_OCCUPIED
    return img[::-1]


def write_map_server(m: OccupancyMap, pgm: Path, yaml_path: Path) -> None:
    """Write ``pgm`` (binary P5) and its map_server ``yaml_path`` atomically."""
    img = to_pgm_pixels(m.grid)
    h, w = img.shape
    write_bytes(pgm, f"P5\n{w} {h}\n255\n".encode() + img.tobytes())
    meta: dict[str, Any] = {
        "image": pgm.name,
        "mode": "trinary",
        "resolution": float(m.resolution),
        "origin": [float(m.origin[0]), float(m.origin[1]), 0.0],
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESH,
        "free_thresh": FREE_THRESH,
    }
    write_text(yaml_path, yaml.safe_dump(meta, sort_keys=False))


def read_pgm(path: Path) -> np.ndarray:
    """Read a binary (P5, 8-bit) PGM as a (rows, cols) uint8 image."""
    data = Path(path).read_bytes()
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    if fields[0] != b"P5" or int(fields[3]) > 255:
        raise ValueError(f"{path}: not an 8-bit binary PGM")
    w, h = int(fields[1]), int(fields[2])
    return np.frombuffer(data, dtype=np.uint8, count=w * h, offset=pos + 1).reshape(h, w)


def write_preview(m: OccupancyMap, path: Path, path_xy: np.ndarray | None, title: str) -> None:
    """PNG preview: free white, occupied black, inflated grey-red, unknown grey, driven path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rgb = np.full((*m.grid.shape, 3), 0.55)
    rgb[m.grid == FREE] = 1.0
    rgb[(m.grid == FREE) & m.lethal] = (0.95, 0.75, 0.75)
    rgb[m.grid == OCCUPIED] = 0.0
    rgb[m.grid == UNKNOWN] = 0.55
    h, w = m.grid.shape
    extent = (
        m.origin[0],
        m.origin[0] + w * m.resolution,
        m.origin[1],
        m.origin[1] + h * m.resolution,
    )
    fig, ax = plt.subplots(figsize=(8, 8 * h / max(w, 1) + 0.5), dpi=120)
    ax.imshow(rgb, origin="lower", extent=extent, interpolation="nearest")
    if path_xy is not None and path_xy.shape[0]:
        ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="tab:blue", lw=1.0, label="driven path")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x [m] (odom)")
    ax.set_ylabel("y [m] (odom)")
    ax.set_title(title, fontsize=9)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
